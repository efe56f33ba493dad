"""The ``recouple`` command line: one entry point over the library, the service and the worker."""
