# One contact-aware region of a segmented object (paper §3.1).
int32 id
uint32 num_points
geometry_msgs/Point centroid        # [m], object frame
geometry_msgs/Vector3 mean_normal   # inward unit normal averaged over the region
