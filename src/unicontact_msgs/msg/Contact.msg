# One contact between a robot link and the object.
geometry_msgs/Point position        # [m] on the object surface, in the ContactSet's header frame
geometry_msgs/Vector3 normal        # inward unit normal of the object surface at position
geometry_msgs/Vector3 force         # [N], applied by the robot to the object, header frame
string link                         # robot link (frame) making the contact
geometry_msgs/Point link_point      # [m] the contact point in that link's frame, on its collision surface
int32 region                        # index of the contact region it was chosen from
