target_sources(physeme PRIVATE contact.cc)
# The contact and dynamics headers live beside their sources: "contact/contact.h".
target_include_directories(physeme PUBLIC ${PROJECT_SOURCE_DIR}/src)
physeme_test(contact_test contact_test.cc)
