# unicontact_control: joint_command_node + sim_arm_driver (issue #9).
# Units: rad, rad/s, m, s, N m/rad. Tolerances are explicit and non-zero on purpose:
# Kinova's stock configs leave them 0, which means "unchecked".
# Keys are /**/NAME so a node started in a namespace (-r __ns:=/x) gets them too; topic
# names are relative (resolved in the node's namespace: /unicontact/object in the root).
/**/joint_command_node:
  ros__parameters:
    joint_state_max_age_s: 0.5      # /joint_states older than this -> ROBOT_STATE_STALE
    start_tolerance: 0.01           # max drift of the measured state at start [rad]
    start_settle_timeout_s: 1.0     # wait this long for a moving arm to come to rest
    start_check_window_s: 0.1       # two measurements this far apart must agree
    arm_limit_margin: 0.05          # kept from the arm URDF limits [rad]
    gripper_limit_margin: 0.02      # kept from the finger URDF limits (0 .. 0.986 rad)
    arm_path_tolerance: 0.1         # max |desired - measured| while moving [rad]
    gripper_path_tolerance: 0.15    # fingers; widened by the squeeze offset when squeezing
    goal_tolerance: 0.02            # max final error at the retreat target [rad]
    goal_time_tolerance_s: 1.0      # time after the trajectory end to get there
    monitor_rate_hz: 50.0
    point_period_s: 0.05            # spacing of JointTrajectory points
    start_delay_s: 0.05             # header.stamp = now + this
    default_speed_scale: 0.5        # goal.speed_scale 0 -> this fraction of the limits
    default_hold_time_s: 1.0        # goal.hold_time_sec 0 -> this [s]
    max_hold_time_s: 30.0
    approach_distance: 0.05         # approach offset out along the contact normals [m]
    retreat_distance: 0.08          # retreat offset [m]
    scene_topic: unicontact/object  # SegmentedObject: support plane, outline, clutter
    scene_clearance: 0.005          # approach / retreat keep this far from them [m]
    scene_max_age_s: 60.0           # an older scene refuses goals (SENSOR_STALE) [s]
    table_thickness: 0.04           # the support's box under its plane [m]
    transit_max_checks: 30000       # straight approach through the scene: a transit (OMPL) may
                                    # spend this many state checks (a work budget, not time)
    transit_time_limit_s: 120.0     # safety cap on that search [s]
    transit_clearance: 0.003        # transit states keep this much more clearance [m]
    require_scene: false            # true: refuse goals while no fresh scene is known
    arm_stiffness: 150.0            # joint stiffness K of the arm joints [N m/rad]
    finger_stiffness: 2.0           # K of the coupled finger DOF (finger1 drives all 3)
    max_squeeze_offset: 0.3         # larger K^-1 J^T f offsets are refused [rad]
    preempt_timeout_s: 2.0
    diagnostics_period_s: 1.0

/**/sim_arm_driver:
  ros__parameters:
    rate_hz: 100.0                  # integration + /joint_states rate (MOVO: 100 Hz)
    velocity_scale: 1.0             # fraction of the Kinova driver velocity limits
    # MoveIt "homed" pose (movo_facts.md §1.6); left arm sign-flipped. Fingers open.
    initial_positions:
      right_arm: [-1.5, -0.2, -0.15, -2.0, 2.0, -1.2354, -1.1]
      left_arm: [1.5, 0.2, 0.15, 2.0, -2.0, 1.2354, 1.1]
      right_gripper: [0.0, 0.0, 0.0]
      left_gripper: [0.0, 0.0, 0.0]
    linear_joint: 0.0               # torso [m]; the planner models lock it at 0
    pan_joint: 0.0
    tilt_joint: 0.0
