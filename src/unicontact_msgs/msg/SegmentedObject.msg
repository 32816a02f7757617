# An object cloud with inward normals, split into contact regions.
std_msgs/Header header
sensor_msgs/PointCloud2 cloud       # fields x y z normal_x normal_y normal_z (inward), header frame
int32[] labels                      # region id per point, same order as cloud
ContactRegion[] regions
geometry_msgs/Point center_of_mass  # [m], header frame
# How far to trust the normals (the refinement narrows its cones by their doubt):
bool normals_estimated              # the normals were estimated from the points
bool exact_points                   # the points lie on the surface (no depth noise was found)
# The scene around the object (optional; empty when unknown). joint_command_node refuses
# approach / retreat motions that pass through it.
float64[] support_plane             # (a, b, c, d): a x + b y + c z + d = 0 [m], header frame, unit normal up
geometry_msgs/Point[] support_outline  # convex hull of the support's points, on the plane, header frame
sensor_msgs/PointCloud2 obstacles   # fields x y z: scene points above the support that are not the object (clutter), header frame
