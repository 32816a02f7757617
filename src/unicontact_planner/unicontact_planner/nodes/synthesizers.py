"""Cached pipelines for the nodes: one ContactSynthesizer per (robot, contact frames,
locked joints), built once (building one samples the robot densely: seconds, minutes for
MOVO on a loaded machine) and reused.

- Builds run on their own thread (one per model, started by the first request or by
  `preload`), never on a request's: `use(robot, frames, locked, deadline)` waits for the
  build at most until the request's deadline, then raises Timeout (stage "setup": the
  build goes on and the model is cached for the next request). A failed build (unknown
  robot, bad URDF) raises its error and is retried by the next request.
- A ContactSynthesizer is not thread-safe: `use` is a context manager that holds the
  model's lock while the request runs (waiting for it at most until the deadline:
  Timeout, stage "queue"). Requests for different models run concurrently.
- `preload(names)` starts the builds at start-up (the node advertises its service at
  once); `status()` lists the models ready and being built (/diagnostics).
"""

from __future__ import annotations

import contextlib
import functools
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field

from unicontact_perception.deadline import Deadline
from unicontact_perception.errors import Timeout

from ..pipeline import ContactSynthesizer, SynthesisConfig
from ..robots import load_robot
from ..robots.catalog import bundled_specs


@functools.lru_cache(maxsize=64)
def _lockable(robot: str) -> tuple[tuple[str, float], ...]:
    spec = bundled_specs().get(robot)
    return tuple(sorted((spec.locked_joints if spec else {}).items()))


def model_key(robot: str, contact_frames=(), locked: dict | None = None) -> tuple:
    """(robot, frames, locked joints with a bundled robot's defaults filled in): one key
    per robot model (stages.locked_joints without loading the robot)."""
    lockable = dict(_lockable(robot))
    lockable.update({k: float(v) for k, v in (locked or {}).items() if k in lockable})
    return robot, tuple(contact_frames), tuple(sorted(lockable.items()))


@dataclass
class _Build:
    started: float = field(default_factory=time.monotonic)
    done: threading.Event = field(default_factory=threading.Event)
    error: BaseException | None = None


class SynthesizerCache:
    def __init__(self, config: SynthesisConfig, max_entries: int = 6, logger=None) -> None:
        self.config = config
        self.max_entries = max_entries
        self._entries: OrderedDict[tuple, tuple[ContactSynthesizer, threading.Lock]] = OrderedDict()
        self._builds: dict[tuple, _Build] = {}
        self._lock = threading.Lock()
        self._logger = logger

    key = staticmethod(model_key)

    def _start_build(self, key: tuple) -> _Build:
        """The build of `key`, started now unless it runs already (call with _lock held)."""
        build = self._builds.get(key)
        if build is None:
            build = self._builds[key] = _Build()
            threading.Thread(target=self._build, args=(key, build), daemon=True,
                             name=f"build-{key[0]}").start()
        return build

    def _build(self, key: tuple, build: _Build) -> None:
        robot, frames, locked = key
        try:
            model = load_robot(robot, list(frames) or None, locked_joints=dict(locked) or None)
            synth = ContactSynthesizer(model, self.config)
            synth.initializer(self.config.init)  # the default initializer's set-up too
            with self._lock:
                self._entries[key] = (synth, threading.Lock())
                while len(self._entries) > self.max_entries:
                    self._entries.popitem(last=False)
            if self._logger:
                self._logger.info(f"pipeline for {robot} ready "
                                  f"({time.monotonic() - build.started:.1f} s)")
        except Exception as exc:  # noqa: BLE001 - delivered to the waiting requests
            build.error = exc
            if self._logger:
                self._logger.error(f"cannot build the pipeline of {robot!r}: {exc}")
        finally:
            with self._lock:
                if self._builds.get(key) is build:
                    del self._builds[key]
            build.done.set()

    def _get(self, key: tuple, deadline: Deadline) -> tuple[ContactSynthesizer, threading.Lock]:
        while True:
            with self._lock:
                if key in self._entries:
                    self._entries.move_to_end(key)
                    return self._entries[key]
                build = self._start_build(key)
            while not build.done.wait(min(max(deadline.remaining(), 0.0), 1.0)):
                if deadline.expired():
                    raise Timeout(f"the pipeline of {key[0]} is still being built "
                                  f"({time.monotonic() - build.started:.0f} s so far); it is "
                                  "kept when done: retry", stage="setup", robot=key[0])
            if build.error is not None:
                raise build.error
            # built (or evicted again at once by other builds): look it up again

    @contextlib.contextmanager
    def use(self, robot: str, contact_frames=(), locked: dict | None = None,
            deadline: Deadline | None = None):
        """The synthesizer for this robot model, held for this request (module doc)."""
        deadline = deadline or Deadline.never()
        synth, lock = self._get(model_key(robot, contact_frames, locked), deadline)
        while not lock.acquire(timeout=min(max(deadline.remaining(), 0.0), 1.0)):
            if deadline.expired():
                raise Timeout(f"the pipeline of {robot} is busy with another request",
                              stage="queue", robot=robot)
        try:
            yield synth
        finally:
            lock.release()

    def preload(self, robots) -> None:
        """Start building these robots' default models (no wait)."""
        with self._lock:
            for name in robots:
                self._start_build(model_key(name))

    def status(self) -> dict[str, list[str]]:
        """{"ready": [robot names], "building": [robot names]} (diagnostics)."""
        with self._lock:
            return {"ready": [k[0] for k in self._entries],
                    "building": [k[0] for k in self._builds]}
