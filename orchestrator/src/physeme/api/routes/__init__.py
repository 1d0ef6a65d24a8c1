"""The REST service's routers: jobs, the catalog (captures, models), operations."""
