# K region ids (repeats allowed) whose friction cones can produce the target wrench.
int32[] regions
bool feasible
float64 margin                      # how robustly the set produces the wrench (higher = better)
