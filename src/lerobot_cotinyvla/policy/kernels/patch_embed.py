"""Qwen3.5's vision patch embedding as the matrix product it is.

The patch embedding is a Conv3d whose kernel is its stride and its whole input, one patch (3 channels x
2 frames x 16 x 16 pixels): each output is the dot product of a flattened patch with a flattened
filter. The CPU's convolution kernels (oneDNN) do not take that shortcut: in a training step of the
CPU preset its backward alone took 5 ms of the step's 0.24 s (torch profiler, one thread), where the
same product as a matmul takes under 1 ms forward and backward. Same module, weights and names
(`proj.weight` keeps its Conv3d shape, so checkpoints are unchanged); the same sums in another order.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn
from transformers.models.qwen3_5.modeling_qwen3_5 import Qwen3_5VisionPatchEmbed


class MatmulPatchEmbed(Qwen3_5VisionPatchEmbed):
    def forward(self, hidden_states: torch.Tensor) -> torch.Tensor:
        weight = self.proj.weight
        patches = hidden_states.reshape(-1, weight[0].numel()).to(weight.dtype)
        return F.linear(patches, weight.reshape(weight.shape[0], -1), self.proj.bias)


def enable_matmul_patch_embed(backbone: nn.Module) -> None:
    """Compute ``backbone``'s vision patch embedding as one matmul (see the module docstring)."""
    for module in backbone.modules():
        if type(module) is Qwen3_5VisionPatchEmbed:
            module.__class__ = MatmulPatchEmbed
