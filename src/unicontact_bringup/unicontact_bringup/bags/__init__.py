"""rosbag2 mcap bags: writer/reader (bagio), schema/consistency checker (check), the
Kinect table-top scene bag generator (scene_bag), playback into a live graph (replay)."""
