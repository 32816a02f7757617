"""A bounded request queue served by a worker pool; every request answered by its deadline.

ROS-free (no rclpy import): synthesis_node wraps it (issue #23).

    pool = RequestPool(workers=2, queue_size=8, grace_s=0.25, late=timeout_answer)
    ticket = pool.submit(work, deadline)      # None: queue full -> answer BUSY at once
    ticket.add_done_callback(answer)          # the work's result, or late(ticket)
    pool.close()

- `submit` never blocks: a ticket waits in a queue of `queue_size`; `workers` threads
  run `work(ticket)` (ticket.deadline: when to stop, ticket.stage: what it is doing,
  set by the work for the answer of a late request). Exceptions of `work` are its
  result (`ticket.error`).
- A watchdog thread finishes every ticket whose deadline + grace_s passes first with
  `late(ticket)`, so a request is always answered by then, whatever its work is doing
  (a thread cannot be killed: a late work runs on until its next deadline check and its
  result is dropped). A queued ticket already answered is skipped by the workers.
- `stats()`: capacity, queued, running, served, late, busy refusals and the mean service
  time (for the retry hint of a BUSY answer: `retry_after_s()`).
Every wait has a timeout; no lock is held while work or a callback runs.
"""

from __future__ import annotations

import heapq
import itertools
import queue
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

from unicontact_perception.deadline import Deadline


@dataclass(eq=False)
class Ticket:
    """One admitted request. `stage`: what its work does now ("queue" until it starts)."""

    deadline: Deadline
    answer_by: float                      # time.monotonic() [s]: deadline + grace
    stage: str = "queue"
    started: float | None = None          # time.monotonic() when a worker took it
    result: Any = None
    error: BaseException | None = None
    late: bool = False                    # answered by the watchdog
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)
    _done: threading.Event = field(default_factory=threading.Event, repr=False)
    _callbacks: list = field(default_factory=list, repr=False)

    def done(self) -> bool:
        return self._done.is_set()

    def wait(self, timeout: float) -> bool:
        return self._done.wait(timeout)

    def add_done_callback(self, fn: Callable[[Ticket], None]) -> None:
        """fn(ticket) once finished (at once, in this thread, if it already is)."""
        with self._lock:
            if not self._done.is_set():
                self._callbacks.append(fn)
                return
        fn(self)

    def finish(self, result: Any = None, error: BaseException | None = None,
               late: bool = False) -> bool:
        """Set the outcome; False if another outcome was set first (it stays)."""
        with self._lock:
            if self._done.is_set():
                return False
            self.result, self.error, self.late = result, error, late
            self._done.set()
            callbacks, self._callbacks = self._callbacks, []
        for fn in callbacks:
            fn(self)
        return True


class RequestPool:
    def __init__(self, workers: int, queue_size: int, grace_s: float,
                 late: Callable[[Ticket], Any], name: str = "request") -> None:
        if workers < 1 or queue_size < 0 or grace_s < 0:
            raise ValueError(f"workers >= 1, queue_size >= 0, grace_s >= 0; got {workers}, "
                             f"{queue_size}, {grace_s}")
        self.workers, self.queue_size, self.grace_s = int(workers), int(queue_size), grace_s
        self._late = late
        self._queue: queue.Queue[tuple[Ticket, Callable]] = queue.Queue()
        self._lock = threading.Lock()
        self._wake = threading.Condition(self._lock)
        self._heap: list[tuple[float, int, Ticket]] = []   # watchdog: by answer_by
        self._tickets: set[Ticket] = set()                  # admitted, not yet released
        self._order = itertools.count()
        self._closed = False
        self._admitted = self._running = 0
        self.counts = {"served": 0, "late": 0, "busy": 0, "skipped": 0}
        self._mean_s: float | None = None
        self._threads = [threading.Thread(target=self._worker, name=f"{name}-worker-{i}",
                                          daemon=True) for i in range(self.workers)]
        self._threads.append(threading.Thread(target=self._watchdog, name=f"{name}-watchdog",
                                              daemon=True))
        for t in self._threads:
            t.start()

    @property
    def capacity(self) -> int:
        """Requests in the pool at most: one per worker plus the queue."""
        return self.workers + self.queue_size

    def submit(self, work: Callable[[Ticket], Any], deadline: Deadline) -> Ticket | None:
        """Admit `work` (never blocks); None when the pool is at capacity (BUSY)."""
        ticket = Ticket(deadline, deadline.at + self.grace_s)
        with self._lock:
            if self._closed or self._admitted >= self.capacity:
                self.counts["busy"] += 1
                return None
            self._admitted += 1
            self._tickets.add(ticket)
            heapq.heappush(self._heap, (ticket.answer_by, next(self._order), ticket))
            self._wake.notify()
        self._queue.put((ticket, work))
        return ticket

    def retry_after_s(self) -> float:
        """A retry hint [s]: the time the requests ahead need, at the mean service time."""
        with self._lock:
            mean = self._mean_s if self._mean_s is not None else 1.0
            ahead = self._admitted
        return max(0.5, mean * ahead / self.workers)

    def stats(self) -> dict[str, float]:
        with self._lock:
            return {"workers": self.workers, "queue_size": self.queue_size,
                    "in_pool": self._admitted, "running": self._running,
                    "queued": self._admitted - self._running, **self.counts,
                    "mean_service_s": self._mean_s if self._mean_s is not None else 0.0}

    def active_stages(self) -> list[str]:
        """What the tickets still in the pool are doing (diagnostics)."""
        with self._lock:
            return [t.stage for t in self._tickets]

    def close(self, timeout: float = 2.0) -> None:
        """Stop taking work; queued tickets are answered late; workers finish their work."""
        with self._lock:
            self._closed = True
            pending = list(self._tickets)
            self._wake.notify_all()
        for t in pending:
            t.finish(self._late_result(t), late=True)
        for thread in self._threads:
            thread.join(timeout)

    # --- threads ---------------------------------------------------------------------
    def _late_result(self, ticket: Ticket):
        try:
            return self._late(ticket)
        except Exception as exc:  # noqa: BLE001 - the answer must still come
            return exc

    def _worker(self) -> None:
        while True:
            try:
                ticket, work = self._queue.get(timeout=0.5)
            except queue.Empty:
                with self._lock:
                    if self._closed:
                        return
                continue
            if ticket.done():  # answered by the watchdog while it waited
                self._release(ticket, None, skipped=True)
                continue
            with self._lock:
                self._running += 1
            ticket.started = time.monotonic()
            try:
                result, error = work(ticket), None
            except Exception as exc:  # noqa: BLE001 - an exception is the work's answer
                result, error = None, exc
            ticket.finish(result, error)
            self._release(ticket, time.monotonic() - ticket.started, running=True)

    def _release(self, ticket: Ticket, service_s: float | None, running: bool = False,
                 skipped: bool = False) -> None:
        with self._lock:
            self._admitted -= 1
            self._running -= running
            if skipped:
                self.counts["skipped"] += 1
            elif not ticket.late:
                self.counts["served"] += 1
            if service_s is not None and not ticket.late:
                self._mean_s = service_s if self._mean_s is None else \
                    0.8 * self._mean_s + 0.2 * service_s
            self._tickets.discard(ticket)

    def _watchdog(self) -> None:
        while True:
            due = []
            with self._lock:
                if self._closed:
                    return
                now = time.monotonic()
                while self._heap and self._heap[0][0] <= now:
                    _, _, ticket = heapq.heappop(self._heap)
                    if not ticket.done():
                        due.append(ticket)
                wait = (self._heap[0][0] - now) if self._heap else 1.0
                if not due:
                    self._wake.wait(min(max(wait, 0.001), 1.0))
                    continue
            for ticket in due:
                if ticket.finish(self._late_result(ticket), late=True):
                    with self._lock:
                        self.counts["late"] += 1
