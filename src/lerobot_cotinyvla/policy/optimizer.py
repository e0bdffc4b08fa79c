"""The policy's AdamW: LeRobot's `AdamWConfig`, built as torch's fused kernel.

torch's default AdamW runs a dozen `foreach` passes over the parameter list per step, each a round
of small kernels; the fused kernel updates every parameter in one pass. Same update rule and
settings. On 2 CPU cores a step over the CPU preset's backbone and heads (0.58M parameters in 92
tensors, one thread) took 1.4 ms fused against 9.7 ms. Registered as `--optimizer.type=adamw_fused`,
which the policy's preset uses; `--optimizer.type=adamw` is LeRobot's own.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from lerobot.optim import AdamWConfig
from lerobot.optim.optimizers import OptimizerConfig, OptimizerParams


@OptimizerConfig.register_subclass("adamw_fused")
@dataclass
class FusedAdamWConfig(AdamWConfig):
    def build(self, params: OptimizerParams) -> torch.optim.Optimizer:
        kwargs = asdict(self)
        kwargs.pop("grad_clip_norm")
        return torch.optim.AdamW(params, fused=True, **kwargs)
