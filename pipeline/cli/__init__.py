"""The ``nes`` command line."""
