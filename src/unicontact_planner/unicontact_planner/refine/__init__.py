"""Refinement (§3.3): the force QPs (eq. 2), the trust-region contact loop (eq. 3) and its configuration."""
