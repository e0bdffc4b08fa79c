"""Learning-rate schedule of the paper: linear warmup over a fraction of the run (3%), then constant.

LeRobot's schedulers take warmup as a step count; the paper gives it as a share of the run, so this
config reads `num_training_steps` (`--steps`) when it is built and hands the step count to
transformers' `get_constant_schedule_with_warmup` (rate 0 at the first step, the full rate after the
warmup). The paper does not say what follows the warmup; we keep the rate constant by default, and
``decay="cosine"`` (`--policy.scheduler_decay=cosine`) follows transformers'
`get_cosine_schedule_with_warmup` down to zero at the last step instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from lerobot.optim.schedulers import LRSchedulerConfig
from torch.optim import Optimizer
from torch.optim.lr_scheduler import LambdaLR
from transformers import get_constant_schedule_with_warmup, get_cosine_schedule_with_warmup

from lerobot_cotinyvla.errors import InputError

DECAYS = ("constant", "cosine")


@LRSchedulerConfig.register_subclass("warmup_ratio_constant")
@dataclass
class WarmupRatioSchedulerConfig(LRSchedulerConfig):
    warmup_ratio: float = 0.03
    num_warmup_steps: int | None = None
    decay: str = "constant"  # after the warmup: one of DECAYS

    def warmup_steps(self, num_training_steps: int) -> int:
        if self.num_warmup_steps is not None:
            return self.num_warmup_steps
        return math.ceil(self.warmup_ratio * num_training_steps)

    def build(self, optimizer: Optimizer, num_training_steps: int) -> LambdaLR:
        if not 0.0 <= self.warmup_ratio < 1.0:
            raise InputError(f"scheduler.warmup_ratio: expected a fraction in [0, 1), got {self.warmup_ratio}")
        if self.decay not in DECAYS:
            raise InputError(f"scheduler.decay: expected one of {DECAYS}, got {self.decay!r}")
        warmup = self.warmup_steps(num_training_steps)
        if self.decay == "cosine":
            return get_cosine_schedule_with_warmup(optimizer, warmup, num_training_steps)
        return get_constant_schedule_with_warmup(optimizer, warmup)
