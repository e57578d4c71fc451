"""assignment layer."""
