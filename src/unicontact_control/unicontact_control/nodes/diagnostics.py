"""/diagnostics message of joint_command_node: state age, active goals, tracking error."""

from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue


def diagnostics_msg(stamp, ages: dict, active: dict, last_error: dict,
                    timeout_s: float, scene: dict | None = None) -> DiagnosticArray:
    """One status per arm: OK, WARN (no goal possible: state stale or missing); `scene`
    key-values (the scene the approach / retreat are checked against) on each."""
    out = DiagnosticArray()
    out.header.stamp = stamp
    for side, age in ages.items():
        stale = age is None or age > timeout_s
        status = DiagnosticStatus(
            level=DiagnosticStatus.WARN if stale else DiagnosticStatus.OK,
            name=f"joint_command_node: {side} arm", hardware_id=f"movo_{side}_arm",
            message=("joint state stale" if stale else "ok") +
                    (f", executing ({active[side]})" if side in active else ", idle"))
        status.values = [
            KeyValue(key="state_age_s", value="none" if age is None else f"{age:.3f}"),
            KeyValue(key="active_goal", value=str(side in active).lower()),
            KeyValue(key="phase", value=active.get(side, "")),
            KeyValue(key="active_goals", value=str(len(active))),
            KeyValue(key="max_tracking_error_rad", value=f"{last_error.get(side, 0.0):.4f}"),
        ] + [KeyValue(key=f"scene_{k}", value=str(v)) for k, v in (scene or {}).items()]
        out.status.append(status)
    return out
