"""Package data: well surveys."""
