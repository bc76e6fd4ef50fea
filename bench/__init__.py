"""drillbench: the orchestrating room (CLI, config, recording, campaigns).

Kept import-light on purpose: every other room imports :mod:`bench.errors`.
"""

__version__ = "0.1.0"
