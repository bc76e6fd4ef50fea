"""Built-in campaigns (package data): ``drillbench campaign paper`` and ``latency``."""
