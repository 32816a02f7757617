"""The independent result checker, for tests: ONE implementation lives in the package
(unicontact_planner.scenarios.checks, also used at runtime by `unicontact bench table1`)."""

from unicontact_planner.scenarios.checks import (CHECK_NAMES, FORCE_TOL, LIMIT_TOL, PENETRATION_TOL,  # noqa: F401
                                                 REACH_TOL, SURFACE_TOL, TORQUE_TOL, CheckReport,
                                                 SignedDistance, check_result, read_urdf_joints,
                                                 sample_geometry, urdf_joint_limits)
