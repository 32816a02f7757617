"""Task dictionaries (interfaces.md §2 batch keys) -> result JSON, with reused pipelines.

A task: {"id", "cloud", "wrench", "robot", "contacts"} and optionally "mu", "seed",
"com", "contact_frames", "init", "friction_margin" (0-0.9, default 0.2: forces planned in
the cones of mu x (1 - margin), interfaces.md §6); unknown keys (e.g. "mesh", the true
shape `unicontact simcheck` reads) are ignored. One ContactSynthesizer per
(robot, contact frames) is built on first use and reused for the following tasks.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from unicontact_perception.errors import InvalidInput, UniContactError
from unicontact_perception.object_cloud import load_object_cloud

from .refine.config import check_friction_margin
from .pipeline import DEFAULT_TIME_CAP_S, ContactSynthesizer, SynthesisConfig, failure_result

REQUIRED_KEYS = ("cloud", "wrench", "robot", "contacts")


class BatchRunner:
    """Runs task dicts (interfaces.md §2 batch keys) with one synthesizer per robot.

    time_budget_s: each task's wall-clock cap [s] (0 or inf: none); the pipeline's work
    budget decides the result below it. friction_margin: that of tasks without the key
    (None: the pipeline's default, 0.2)."""

    def __init__(self, time_budget_s: float = DEFAULT_TIME_CAP_S,
                 friction_margin: float | None = None) -> None:
        self.time_budget_s = float(time_budget_s) if time_budget_s > 0 else float("inf")
        self.friction_margin = None if friction_margin is None else check_friction_margin(
            friction_margin)
        self._synthesizers: dict[tuple, ContactSynthesizer] = {}

    def synthesizer(self, robot: str, contact_frames: list[str] | None) -> ContactSynthesizer:
        key = (robot, tuple(contact_frames or ()))
        if key not in self._synthesizers:
            config = SynthesisConfig(time_budget_s=self.time_budget_s)
            self._synthesizers[key] = ContactSynthesizer(robot, config, contact_frames or None)
        return self._synthesizers[key]

    def run_task(self, task: dict, raise_errors: bool = False) -> dict:
        """The result JSON of one task; bad input raises when `raise_errors`, else it
        becomes a `success: false` result."""
        try:
            return self._run(task)
        except (UniContactError, OSError, ValueError, TypeError) as exc:
            if raise_errors:
                raise
            result = failure_result(exc, task.get("robot", ""), task.get("wrench"))
            return result.to_json()

    def _run(self, task: dict) -> dict:
        if not isinstance(task, dict):
            raise InvalidInput(f"a task must be a JSON object, got {type(task).__name__}")
        missing = [k for k in REQUIRED_KEYS if k not in task]
        if missing:
            raise InvalidInput(f"task is missing {', '.join(missing)}", missing=missing)
        com = np.asarray(task.get("com") or [0.0, 0.0, 0.0], dtype=np.float64)
        if com.shape != (3,) or not np.all(np.isfinite(com)):
            raise InvalidInput(f"com must be 3 finite numbers, got {task.get('com')}")
        contacts = task["contacts"]
        if isinstance(contacts, bool) or not isinstance(contacts, int) or contacts < 1:
            raise InvalidInput(f"contacts must be an integer >= 1, got {contacts!r}")
        margin = task.get("friction_margin", self.friction_margin)
        if margin is not None:
            margin = check_friction_margin(margin)   # before the cloud is read
        frames = task.get("contact_frames")
        if isinstance(frames, str):
            frames = [f.strip() for f in frames.split(",") if f.strip()]
        start = time.perf_counter()
        cloud = load_object_cloud(task["cloud"], com=com)
        load_ms = (time.perf_counter() - start) * 1e3
        synth = self.synthesizer(str(task["robot"]), frames)
        result = synth.synthesize(cloud, task["wrench"], num_contacts=contacts,
                                  seed=int(task.get("seed", 0)), init=task.get("init") or None,
                                  mu=float(task.get("mu", 0.5)),
                                  friction_margin=margin).to_json()
        result["timing_ms"]["segmentation"] += load_ms  # reading + normals belong to it
        result["timing_ms"]["total"] += load_ms
        return result

    def run_file(self, tasks_path: Path, out_path: Path) -> dict[str, int]:
        """Run every line of a JSONL file; a bad line becomes a `success: false` line."""
        lines = tasks_path.read_text().splitlines()
        out_path.parent.mkdir(parents=True, exist_ok=True)
        counts = {"total": 0, "success": 0}
        with out_path.open("w") as out:
            for number, line in enumerate(lines, start=1):
                if not line.strip():
                    continue
                try:
                    task = json.loads(line)
                except json.JSONDecodeError as exc:
                    task, error = {}, InvalidInput(f"line {number} is not JSON: {exc.msg}")
                    result = failure_result(error, "").to_json()
                else:
                    result = self.run_task(task)
                result["id"] = task.get("id", number) if isinstance(task, dict) else number
                out.write(json.dumps(result) + "\n")
                out.flush()
                counts["total"] += 1
                counts["success"] += bool(result["success"])
        return counts
