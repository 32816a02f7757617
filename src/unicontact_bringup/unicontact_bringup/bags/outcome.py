"""What a replayed task calls and what it returns: the graph's names the player and its
task client both use, and TaskOutcome (the recorded .../result JSON). Kept apart from
replay.py so the task client (tasks_client.py) needs nothing of the player."""

from __future__ import annotations

from dataclasses import dataclass, field

OBJECT_OUT, SOLUTION_OUT, RESULT_OUT = ("/unicontact/replay/object", "/unicontact/replay/solution",
                                        "/unicontact/replay/result")
SEGMENT_SRV, SYNTH_SRV, EXECUTE_ACTION = ("/unicontact/segment_object",
                                          "/unicontact/synthesize_contacts",
                                          "/unicontact/execute_contacts")


@dataclass
class TaskOutcome:
    id: str
    stage: str = ""                      # the stage that failed ("" = all passed)
    error_code: int = 1
    message: str = ""
    object_points: int = 0
    num_regions: int = 0
    segment_ms: float = 0.0
    stage_times_ms: dict = field(default_factory=dict)
    attempts: int = 0                    # synthesis calls made (seeds tried)
    reachable_arms: list = field(default_factory=list)
    arm: str = ""
    force_error: float = float("nan")
    torque_error: float = float("nan")
    contacts: list = field(default_factory=list)  # [{link, position, force}]
    executed: bool = False
    execute_code: int = 0
    execute_phase: str = ""
    max_tracking_error: float = float("nan")
    execute_s: float = 0.0

    @property
    def success(self) -> bool:
        return self.error_code == 1 and (not self.executed or self.execute_code == 1)
