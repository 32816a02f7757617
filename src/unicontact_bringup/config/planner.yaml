# Planner nodes (unicontact_planner): inference_node, refinement_node, ik_node, synthesis_node.
# Loaded by planner.launch.py on the robot and by tests/ros/test_planner_nodes.py.
# Keys are /**/NAME so a node started in a namespace (-r __ns:=/x) gets them too.
# Parameters are typed and range-checked at start-up (a bad value exits with status 2);
# write floats with a decimal point (3.0, not 3).
# Pipeline tuning (init, time_budget_s, num_regions, friction_margin, max_region_sets,
# proposals_per_set, max_points) defaults to unicontact_planner.pipeline.SynthesisConfig,
# the CLI's values; set them here only to deviate (give synthesis_node and inference_node
# the same ones, and refinement_node the same friction_margin: in distributed mode the
# refinement plans in its own value and inference_node decides region sets in its own).
/**/synthesis_node:
  ros__parameters:
    mode: distributed            # distributed | in_process (read-only)
    preload_robots: ""           # in_process: comma-separated robots built at start-up
    workers: 2                   # requests served at once (worker threads)
    queue_size: 8                # requests waiting for a worker; more are answered BUSY
    answer_grace_s: 0.25         # every answer comes by the request's deadline + this [s]
    joint_state_max_age_s: 0.5   # MOVO: older /joint_states -> ROBOT_STATE_STALE [s]
    torso_quantum_m: 0.001       # MOVO: cached arm models per torso value, rounded [m]
    head_quantum_rad: 0.05       # MOVO: ... and per head pan / tilt, rounded [rad]
    diagnostics_period_s: 1.0
    propose_service: unicontact/propose_contacts   # relative: in this node's namespace
    refine_service: unicontact/refine_contacts
    ik_service: unicontact/solve_contact_ik
    service_wait_s: 5.0          # a stage service absent this long -> SERVICE_UNAVAILABLE [s]
    propose_timeout_s: 10.0      # per-call timeouts -> TIMED_OUT [s]; every call also ends
    refine_timeout_s: 10.0       # at the request's deadline (timeout_sec, from its arrival)
    ik_timeout_s: 30.0           # the first call for a robot builds its model

/**/inference_node:
  ros__parameters:
    preload_robots: ""           # robot-aware initializers: robots built at start-up
    diagnostics_period_s: 1.0

/**/refinement_node:
  ros__parameters:
    diagnostics_period_s: 1.0

/**/ik_node:
  ros__parameters:
    preload_robots: ""           # comma-separated robots built at start-up
    diagnostics_period_s: 1.0
