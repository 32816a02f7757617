"""Contact IK: the paper's two-stage IK (§3.4), the batched multi-seed search and the object's signed distance."""
