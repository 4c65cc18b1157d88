"""The ``cotrans`` command line: the composition root, which only parses arguments and dispatches
to the packages below it (``docs/architecture.md``)."""
