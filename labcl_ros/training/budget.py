"""A wall-clock budget for one training run (`labcl_train --budget-min M`).

The run must have ended M minutes after it started, whatever its epoch count says. Ending takes a
validation on the (bounded) validation sets and the checkpoints, so before training the trainer
measures what they cost here (`closing_s`); while it trains it keeps the steps' recent duration
(`step_s`). After each step, training stops when what is left would not cover one more step and
the closing work. The stop is checked only after a step, so a run always trains at least one.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

# The closing estimate is scaled and padded: validation extrapolates from a few images, and a
# busy machine (or the first CUDA kernels) makes any one measurement short.
CLOSING_SAFETY = 1.5
CLOSING_MARGIN_S = 2.0
# Weight of the newest step in the running step time: a slow first step (data loader start,
# CUDA warm-up) fades within a few steps.
STEP_SMOOTHING = 0.3


@dataclass
class TimeBudget:
    deadline: float  # time.monotonic() by which the run must have ended
    closing_s: float = 0.0  # validating and writing the checkpoints, as measured before training
    step_s: float = 0.0  # the recent steps' duration, data loading included

    @classmethod
    def from_minutes(cls, minutes: float, started: float) -> TimeBudget:
        """The budget of a run that started at `started` (time.monotonic()) and may last `minutes`."""
        if not minutes >= 0:
            raise ValueError(f"a time budget must be >= 0 minutes, got {minutes}")
        return cls(started + 60.0 * minutes)

    def left(self) -> float:
        return self.deadline - time.monotonic()

    def note_step(self, seconds: float) -> None:
        self.step_s = seconds if self.step_s == 0.0 else (1 - STEP_SMOOTHING) * self.step_s + STEP_SMOOTHING * seconds

    def spent(self) -> bool:
        """True when one more step would leave too little time to close the run."""
        return self.left() < self.step_s + CLOSING_SAFETY * self.closing_s + CLOSING_MARGIN_S
