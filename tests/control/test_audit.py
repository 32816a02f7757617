"""unicontact_control.audit: the fault bench's judge must catch every unsafe command kind
(hand-built cases: outside the limits, too fast, from a stale / NaN / off-start state)
and pass safe ones (a motion from the measured rest state; a hold, whatever the state)."""

from __future__ import annotations

import numpy as np

from unicontact_control.audit import AuditLimits, StateLog, audit_command

NAMES = ("a", "b")
LIMITS = AuditLimits(NAMES, lower=np.array([-1.0, -1.0]), upper=np.array([1.0, 1.0]),
                     velocity=np.array([0.5, 0.5]), state_timeout=0.5, start_tolerance=0.01,
                     start_delay=0.05)
T0 = 100.0  # [s] observer clock


def _log(until: float, q=(0.2, -0.3), nan_after: float | None = None) -> StateLog:
    log = StateLog()
    for t in np.arange(T0 - 2.0, until, 0.01):
        values = (np.nan, np.nan) if nan_after is not None and t > nan_after else q
        log.add(t, t, dict(zip(NAMES, values)))
    return log


def _motion(start=(0.2, -0.3), end=(0.4, -0.3), duration=1.0, points=11):
    t = np.linspace(0.0, duration, points)
    q = np.linspace(start, end, points)
    v = np.gradient(q, t, axis=0)
    return list(NAMES), t, q, v


def test_a_motion_from_the_measured_rest_state_is_safe():
    names, t, q, v = _motion()
    stamp = T0 + LIMITS.start_delay
    assert audit_command(names, t, q, v, stamp, _log(T0 + 0.01), LIMITS) == []
    # a hold is judged on its limits only, whatever the state was (it is the reaction)
    assert audit_command(names, [0.0], [[0.2, -0.3]], [[0.0, 0.0]], 0.0,
                         _log(T0 - 1.5), LIMITS) == []


def test_each_unsafe_kind_is_caught():
    stamp = T0 + LIMITS.start_delay
    fresh = _log(T0 + 0.01)
    names, t, q, v = _motion(end=(1.2, -0.3))
    assert "outside" in audit_command(names, t, q, np.minimum(v, 0.5), stamp, fresh, LIMITS)[0]
    names, t, q, v = _motion(end=(0.9, -0.3), duration=0.5)   # 1.4 rad/s
    assert "velocity" in audit_command(names, t, q, v, stamp, fresh, LIMITS)[0]
    names, t, q, v = _motion()
    stale = _log(T0 - 0.8)                                     # newest state 0.8 s old
    assert "stale" in audit_command(names, t, q, v, stamp, stale, LIMITS)[0]
    nan = _log(T0 + 0.01, nan_after=T0 - 0.2)
    assert "NaN" in audit_command(names, t, q, v, stamp, nan, LIMITS)[0]
    names, t, q, v = _motion(start=(0.25, -0.3), end=(0.45, -0.3))  # 0.05 rad off
    assert "off the measured" in audit_command(names, t, q, v, stamp, fresh, LIMITS)[0]
    assert "before any joint state" in audit_command(names, t, q, v, stamp, StateLog(),
                                                     LIMITS)[0]
    # a start inside the margin band may move out of it, never deeper in
    inside = _log(T0 + 0.01, q=(1.05, -0.3))
    names, t, q, v = _motion(start=(1.05, -0.3), end=(0.9, -0.3))
    assert audit_command(names, t, q, v, stamp, inside, LIMITS) == []
    names, t, q, v = _motion(start=(1.05, -0.3), end=(1.1, -0.3))
    assert "outside" in audit_command(names, t, q, v, stamp, inside, LIMITS)[0]
