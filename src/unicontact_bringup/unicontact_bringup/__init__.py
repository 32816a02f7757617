"""unicontact_bringup."""
