"""unicontact_planner."""
