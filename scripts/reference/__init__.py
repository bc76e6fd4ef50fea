"""The reference pages of the docs site, rendered from the code (scripts/gen_reference.py
writes them): one module per group of pages, the prose a person writes in prose.py."""
