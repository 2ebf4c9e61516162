"""The ``jaxsoft`` command line: argument parsing and printing only, on the public library."""
