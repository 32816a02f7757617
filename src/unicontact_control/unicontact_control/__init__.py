"""unicontact_control."""
