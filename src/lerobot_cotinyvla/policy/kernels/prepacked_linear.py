"""oneDNN-prepacked weights for bfloat16 inference on the CPU.

A decode step multiplies one token by every weight matrix, so its cost is reading the weights. On
the CPU, `F.linear` takes a bfloat16 weight in its plain layout on every call; a copy reordered
once into oneDNN's blocked layout makes the step's matrix products about 1.5x faster
(`benchmarks/kernels_cpu.py`). At the full-size model's shapes, one-row calls (decode steps) and
weights with up to 1024 inputs give stock `F.linear`'s bits. Multi-row calls on wider weights can
differ where oneDNN runs AMX kernels: both paths sum in different orders there, and about one
output in 10,000 rounds to the neighbouring bfloat16 value (`benchmarks/prepacked_identity_cpu.py`;
the tiny model's 64x64 projections can differ the same way). The copy is made on the first
gradient-free call and made again whenever the weight changes (an optimizer step,
`load_state_dict`, a move), so training is unaffected. It costs one more copy
of the weights in host memory (`prepack_cpu_linears=false` turns it off). Compiled code takes
`F.linear`: the cached copy is eager-only state.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch
from torch import nn


def packing_supported() -> bool:
    """oneDNN with bfloat16 kernels, and the (private) torch ops that inductor's CPU freezing uses too."""
    ops = ("_reorder_linear_weight", "_linear_pointwise", "_is_mkldnn_bf16_supported")
    return (
        torch.backends.mkldnn.is_available()
        and all(hasattr(torch.ops.mkldnn, op) for op in ops)
        and torch.ops.mkldnn._is_mkldnn_bf16_supported()
    )


class PrepackedLinear(nn.Linear):
    """`nn.Linear` whose gradient-free bfloat16 CPU calls use a cached oneDNN weight layout."""

    def forward(self, input: torch.Tensor) -> torch.Tensor:
        if not self.uses_packed_weight(input):
            return super().forward(input)
        return torch.ops.mkldnn._linear_pointwise(input, self.packed_weight(), self.bias, "none", [], "")

    def uses_packed_weight(self, input: torch.Tensor) -> bool:
        bf16 = torch.bfloat16
        return (
            not torch.is_grad_enabled()
            and not torch.compiler.is_compiling()  # the cached oneDNN copy is eager-only state
            and input.device.type == "cpu"
            and input.dtype == self.weight.dtype == bf16
            and (self.bias is None or self.bias.dtype == bf16)
        )

    def packed_weight(self) -> torch.Tensor:
        # Keyed on storage and version counter: any in-place change or move of the weight repacks it.
        key = (self.weight.data_ptr(), self.weight._version)
        cached = self.__dict__.get("_packed")
        if cached is None or cached[0] != key:
            cached = (key, torch.ops.mkldnn._reorder_linear_weight(self.weight.detach(), 1))
            self.__dict__["_packed"] = cached
        return cached[1]

    def __getstate__(self) -> dict:
        # The packed copy is an opaque oneDNN tensor: copies and pickles leave it out and repack.
        state = self.__dict__.copy()
        state.pop("_packed", None)
        return state


def enable_prepacked_linears(module: nn.Module) -> int:
    """Give every `nn.Linear` of ``module`` the prepacked inference path; how many (0 if unsupported)."""
    if not packing_supported():
        return 0
    linears = [m for m in module.modules() if type(m) is nn.Linear]
    for linear in linears:
        linear.__class__ = PrepackedLinear
    return len(linears)


def prepacked_linears(module: nn.Module) -> list[PrepackedLinear]:
    return [m for m in module.modules() if isinstance(m, PrepackedLinear)]


@contextmanager
def stock_linears(module: nn.Module) -> Iterator[None]:
    """Run ``module`` with plain `nn.Linear` calls (what the paper's code runs); prepacking returns after."""
    linears = prepacked_linears(module)
    for linear in linears:
        linear.__class__ = nn.Linear
    try:
        yield
    finally:
        for linear in linears:
            linear.__class__ = PrepackedLinear
