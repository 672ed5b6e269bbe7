"""Sub-commands of the ``testbed`` command, one module each."""
