"""Contact proposals: the initializers (heuristic, random, network), hand templates and the residual ranking they share."""
