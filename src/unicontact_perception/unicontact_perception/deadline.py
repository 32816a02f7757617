"""The one deadline type every stage checks (issue #23: `timeout_sec` end to end).

    deadline = Deadline.after(3.0)          # 3 s from now (time.monotonic())
    check_deadline(deadline, "region_sets") # raises errors.Timeout once it has passed
    deadline.remaining()                    # [s], <= 0 once passed

Stages take an optional `deadline: Deadline | None` (None: no limit) and call
`check_deadline` between units of work they can stop after (a k-means restart, a batch
of NNLS solves, one refinement iteration, one proposal). The Timeout they raise carries
`stage` (who noticed) and `budget_s` in its details; the pipeline turns it into a
TIMED_OUT result with that failed_stage. ROS-free; absolute time is time.monotonic().
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

from .errors import Timeout


@dataclass(frozen=True)
class Deadline:
    """An absolute time.monotonic() instant `at` [s]; `budget_s` is what it was set
    from (for messages)."""

    at: float
    budget_s: float = math.inf

    @classmethod
    def after(cls, seconds: float) -> Deadline:
        seconds = float(seconds)
        return cls(time.monotonic() + seconds, seconds)

    @classmethod
    def never(cls) -> Deadline:
        return cls(math.inf)

    def remaining(self) -> float:
        """Seconds left (negative once passed; inf for never)."""
        return self.at - time.monotonic()

    def expired(self) -> bool:
        return time.monotonic() > self.at

    def check(self, stage: str) -> None:
        """Raise Timeout (details: stage, budget_s, late_s) once the deadline has passed."""
        late = time.monotonic() - self.at
        if late > 0:
            raise Timeout(f"{stage}: time budget {self.budget_s:g} s spent", stage=stage,
                          budget_s=self.budget_s, late_s=late)


def check_deadline(deadline: Deadline | None, stage: str) -> None:
    """deadline.check(stage), or nothing when there is no deadline."""
    if deadline is not None:
        deadline.check(stage)
