# An object cloud with inward normals, split into contact regions.
std_msgs/Header header
sensor_msgs/PointCloud2 cloud       # fields x y z normal_x normal_y normal_z (inward), header frame
int32[] labels                      # region id per point, same order as cloud
ContactRegion[] regions
geometry_msgs/Point center_of_mass  # [m], header frame
