# A synthesized contact set: contacts, forces and the robot configuration that makes them.
std_msgs/Header header              # frame of every position, force and pose below
string robot                        # bundled robot name or URDF path
Contact[] contacts
geometry_msgs/Pose base_pose        # the URDF root link's pose in the header frame
sensor_msgs/JointState joint_state  # every non-fixed joint: name[] and position[] [rad or m]
geometry_msgs/Wrench wrench_target  # [N], [N m] about center_of_mass
geometry_msgs/Wrench wrench_achieved
geometry_msgs/Point center_of_mass  # [m] torque reference point, header frame
float64 force_error                 # [N]   norm of achieved - target force
float64 torque_error                # [N m] norm of achieved - target torque
float64 optimization_distance       # [m] mean distance refinement moved the contacts (OD)
float64 friction_coefficient        # mu the forces satisfy
