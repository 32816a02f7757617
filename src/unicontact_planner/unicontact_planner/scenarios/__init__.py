"""Scenario material shared by benches, learning and tests: third-party assets (fetched at
run time into a cache, never vendored)."""
