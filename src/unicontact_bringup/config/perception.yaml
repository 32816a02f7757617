# segmentation_node (unicontact_perception): Kinect cloud -> target object -> contact regions.
# Loaded by perception.launch.py on the robot and by tests/ros/test_segmentation_node.py.
# Every parameter is read-only and range-checked at start-up (a bad value exits non-zero).
# Floats must be written with a decimal point (0.0, not 0): parameters are typed.
# Keys are /**/NAME so a node started in a namespace (-r __ns:=/x) gets them too; topic
# names are relative (resolved in the node's namespace: /joint_states in the root).
/**/segmentation_node:
  ros__parameters:
    # --- input -----------------------------------------------------------------------
    cloud_topic: movo_camera/point_cloud/points    # older MOVO images: kinect2/qhd/points
    joint_states_topic: joint_states
    # best_effort = SensorDataQoS (matches any publisher). reliable: only for a reliable
    # publisher (a bag replay, most ROS 2 camera drivers); Fast DDS over UDP often loses a
    # best-effort 8 MB QHD cloud whole (one lost fragment drops the sample).
    cloud_reliability: best_effort
    continuous: true            # process every new frame (newest only); false = on request
    processing_rate_hz: 10.0    # upper bound of continuous processing [Hz]
    stale_timeout_s: 1.0        # newest frame older than this -> SENSOR_STALE [s]
    # --- camera pose: head chain (movo_facts.md §3.4) with the last /joint_states values
    # of linear_joint, pan_joint, tilt_joint; these defaults for joints never received.
    # Or set camera_pose: [16 numbers, row-major 4x4 optical frame in base_link].
    use_joint_states: true
    joint_state_max_age_s: 1.0  # diagnostics warn when the head joint values are older [s]
    torso: 0.0                  # [m]
    pan: 0.0                    # [rad]
    tilt: 0.0                   # [rad], + looks up
    # --- scene extraction (unicontact_perception.scene.SceneConfig), base_link [m] ----------
    object_frame: base_link
    workspace_min: [0.2, -1.0, 0.2]
    workspace_max: [2.0, 1.0, 1.8]
    voxel_size: 0.005
    outlier_neighbors: 20
    outlier_std_ratio: 2.5
    plane_distance: 0.008
    plane_iterations: 300
    max_plane_tilt: 0.35        # [rad]
    cluster_eps: 0.02
    cluster_min_points: 20
    normal_knn: 20
    seed: 0
    # --- contact-aware segmentation (paper §3.1) -------------------------------------------
    num_regions: 16             # S (a request's num_regions = 0 uses this)
    segmentation_restarts: 4
    segmentation_iterations: 20
    # --- RViz / health --------------------------------------------------------------------
    publish_markers: true
    marker_point_size: 0.005    # [m]
    marker_arrow_length: 0.05   # [m]
    marker_lifetime_s: 0.0      # 0 = forever
    diagnostics_period_s: 1.0
