"""Cached pipelines for the nodes: one ContactSynthesizer per (robot, contact frames,
locked joints), built once (building one samples the robot densely: seconds) and reused.

`SynthesizerCache.get(...)` is thread-safe; concurrent callers for the same key wait for
one build. `preload(names)` builds in a background thread at start-up, so the node
advertises its services at once and the first request does not pay the build.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import replace

from ..pipeline import ContactSynthesizer, SynthesisConfig
from ..robots import load_robot
from ..stages import locked_joints


class SynthesizerCache:
    def __init__(self, config: SynthesisConfig, max_entries: int = 6, logger=None) -> None:
        self.config = config
        self.max_entries = max_entries
        self._entries: OrderedDict[tuple, ContactSynthesizer] = OrderedDict()
        self._key_locks: dict[tuple, threading.Lock] = {}
        self._lock = threading.Lock()
        self._logger = logger

    @staticmethod
    def key(robot: str, contact_frames=(), locked: dict | None = None) -> tuple:
        return (robot, tuple(contact_frames), tuple(sorted((locked or {}).items())))

    def get(self, robot: str, contact_frames=(), locked: dict | None = None) -> ContactSynthesizer:
        """The synthesizer for this robot model (UnknownRobot / RobotModelError if none)."""
        locked = locked_joints(robot, contact_frames, locked)  # canonical: defaults filled in
        key = self.key(robot, contact_frames, locked)
        with self._lock:
            if key in self._entries:
                self._entries.move_to_end(key)
                return self._entries[key]
            key_lock = self._key_locks.setdefault(key, threading.Lock())
        with key_lock:
            with self._lock:
                if key in self._entries:
                    return self._entries[key]
            model = load_robot(robot, list(contact_frames) or None, locked_joints=locked or None)
            synth = ContactSynthesizer(model, self.config)
            with self._lock:
                self._entries[key] = synth
                while len(self._entries) > self.max_entries:
                    self._entries.popitem(last=False)
            return synth

    def preload(self, robots) -> threading.Thread:
        def work():
            for name in robots:
                try:
                    self.get(name)
                    if self._logger:
                        self._logger.info(f"pipeline for {name} ready")
                except Exception as exc:  # noqa: BLE001 - a bad name must not kill the node
                    if self._logger:
                        self._logger.error(f"cannot preload robot {name!r}: {exc}")
        thread = threading.Thread(target=work, name="preload", daemon=True)
        thread.start()
        return thread


def with_budget(synth: ContactSynthesizer, budget_s: float) -> ContactSynthesizer:
    """Set the per-request time budget [s] (callers serialise requests per node)."""
    if synth.config.time_budget_s != budget_s:
        synth.config = replace(synth.config, time_budget_s=float(budget_s))
    return synth
