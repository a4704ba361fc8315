"""The ``corobot`` command: one entry point that dispatches to each part's CLI module."""
