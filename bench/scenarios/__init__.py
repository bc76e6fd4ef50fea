"""Package data: built-in scenarios (``paper-a``, ``paper-b``, ``paper-c``)."""
