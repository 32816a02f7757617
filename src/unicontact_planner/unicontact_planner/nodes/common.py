"""Shared pieces of the planner nodes: diagnostics, answers, the last object. Parameters,
QoS and main() are the node toolkit's (unicontact_perception.nodes.toolkit).

- `StageStats` + `DiagnosticsPublisher`: request / failure counts, last and mean stage
  times, extra key-values (staleness) on /diagnostics every `diagnostics_period_s`.
- `error_answer(response, exc)`: error_code / error_message of any exception
  (UniContactError -> its code, anything else INTERNAL_ERROR: the node stays up).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from unicontact_perception.errors import ERROR_CODES, UniContactError, status_of
from unicontact_perception.nodes.toolkit import DIAGNOSTICS_TOPIC, RELIABLE

SUCCESS = ERROR_CODES["SUCCESS"]


def error_answer(response, exc: BaseException, logger=None):
    """Fill error_code / error_message from an exception; unknown ones are logged."""
    response.error_code = ERROR_CODES[status_of(exc)]
    response.error_message = (str(exc) if isinstance(exc, UniContactError)
                              else f"internal error: {type(exc).__name__}: {exc}")
    if logger is not None and not isinstance(exc, UniContactError):
        logger.error(f"unexpected {type(exc).__name__} while answering: {exc}")
    return response


@dataclass
class StageStats:
    """Counts and timings [ms] of one node's requests (thread-safe)."""

    requests: int = 0
    failures: int = 0
    last_status: str = ""
    last_ms: dict[str, float] = field(default_factory=dict)
    total_ms: dict[str, float] = field(default_factory=dict)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def record(self, status: str, times_ms: dict[str, float]) -> None:
        with self._lock:
            self.requests += 1
            self.failures += status != "SUCCESS"
            self.last_status = status
            self.last_ms = dict(times_ms)
            for k, v in times_ms.items():
                self.total_ms[k] = self.total_ms.get(k, 0.0) + float(v)

    def key_values(self) -> list[tuple[str, str]]:
        with self._lock:
            kv = [("requests", str(self.requests)), ("failures", str(self.failures)),
                  ("last_status", self.last_status)]
            kv += [(f"last_{k}_ms", f"{v:.2f}") for k, v in self.last_ms.items()]
            if self.requests:
                kv += [(f"mean_{k}_ms", f"{v / self.requests:.2f}") for k, v in self.total_ms.items()]
        return kv


class DiagnosticsPublisher:
    """Publishes one DiagnosticStatus per period: stats + `extra()` key-values; level from
    `level()` (OK / WARN / ERROR bytes of DiagnosticStatus)."""

    def __init__(self, node, stats: StageStats, period_s: float, extra=None, level=None) -> None:
        self._node, self._stats = node, stats
        self._extra, self._level = extra, level
        self._pub = node.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, RELIABLE)
        self._timer = node.create_timer(period_s, self.publish)
        self._name = f"unicontact: {node.get_fully_qualified_name()}"

    def publish(self) -> None:
        extra = self._extra() if self._extra else []
        level, message = self._level() if self._level else (DiagnosticStatus.OK, "ok")
        status = DiagnosticStatus(level=level, name=self._name, message=message,
                                  hardware_id="unicontact_planner")
        status.values = [KeyValue(key=k, value=v) for k, v in self._stats.key_values() + extra]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self._node.get_clock().now().to_msg()
        self._pub.publish(msg)


def elapsed_ms(since: float) -> float:
    return (time.perf_counter() - since) * 1e3


def request_deadline(request):
    """A stage request's Deadline from its optional timeout_sec (0 or absent: none), set
    at arrival (issue #23: the synthesis node sends what is left of its own deadline)."""
    from unicontact_perception.deadline import Deadline

    seconds = float(getattr(request, "timeout_sec", 0.0) or 0.0)
    if not seconds > 0 or seconds != seconds:
        return None
    return Deadline.after(min(seconds, 3600.0))


class LastObject:
    """The last SegmentedObject decoded (cloud, regions, derived structures), keyed by a
    hash of its bytes: the distributed loop sends the same object with every call."""

    def __init__(self, decode) -> None:
        self._decode, self._key, self._value = decode, None, None
        self._lock = threading.Lock()

    def get(self, msg):
        import hashlib

        import numpy as np

        h = hashlib.blake2b(bytes(msg.cloud.data), digest_size=16)
        h.update(np.asarray(msg.labels, dtype=np.int32).tobytes())
        c = msg.center_of_mass
        h.update(np.array([c.x, c.y, c.z]).tobytes() + msg.header.frame_id.encode())
        key = h.digest()
        with self._lock:
            if key != self._key:
                self._value, self._key = self._decode(msg), key
            return self._value
