"""The ``physeme`` command line: thin commands over the library."""
