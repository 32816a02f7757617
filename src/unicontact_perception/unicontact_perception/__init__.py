"""unicontact_perception."""
