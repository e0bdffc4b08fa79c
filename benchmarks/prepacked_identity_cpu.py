"""Are oneDNN-prepacked bf16 linears bit-identical to stock `F.linear`? Per weight shape, row count, threads.

Usage from the repository root:
    .venv/bin/python benchmarks/prepacked_identity_cpu.py > benchmarks/results/prepacked_identity_cpu.md

The weights are the full-size model's distinct `nn.Linear` shapes (bias as in the model); the row
counts are those its calls see: 1 (a decode step), a few (template phrases), 114 (a frame pair and
the chunk segment), 784 (the vision merger over a frame window), 958 (a full prefill). Both paths
run oneDNN kernels; where they differ they sum in a different order, so a few outputs round to the
neighbouring bfloat16 value (`policy/kernels/prepacked_linear.py` says what follows from it).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

# (out, in, bias): text decoder (Gated DeltaNet, attention, MLP), vision blocks and merger, our heads.
SHAPES = [
    (16, 1024, False), (512, 1024, False), (2048, 1024, False), (3584, 1024, False), (4096, 1024, False),
    (6144, 1024, False), (1024, 2048, False), (1024, 3584, False),
    (2304, 768, True), (768, 768, True), (3072, 768, True), (768, 3072, True), (3072, 3072, True), (1024, 3072, True),
    (1024, 8, True), (1024, 1024, True), (56, 1024, True),
]  # fmt: skip
ROWS = [1, 5, 16, 114, 784, 958]


def differing(out: int, inp: int, bias: bool, rows: int, threads: int) -> tuple[float, float]:
    """Fraction of outputs that differ and the largest difference (0, 0 when bit-identical)."""
    torch.set_num_threads(threads)
    generator = torch.Generator().manual_seed(out * 7 + inp)
    weight = (torch.randn(out, inp, generator=generator) * inp**-0.5).to(torch.bfloat16)
    b = (torch.randn(out, generator=generator) * 0.1).to(torch.bfloat16) if bias else None
    x = torch.randn(1, rows, inp, generator=generator).to(torch.bfloat16)
    packed = torch.ops.mkldnn._reorder_linear_weight(weight, 1)
    stock = F.linear(x, weight, b)
    ours = torch.ops.mkldnn._linear_pointwise(x, packed, b, "none", [], "")
    diff = (stock.float() - ours.float()).abs()
    return float((diff > 0).float().mean()), float(diff.max())


def main() -> None:
    amx = torch.cpu._is_amx_tile_supported()
    print(f"# Prepacked vs stock bf16 linears (torch {torch.__version__}, AMX tiles: {amx})\n")
    print("Cells: bit-identical, or the fraction of outputs that differ / the largest difference.\n")
    header = [f"{rows} rows, {threads} thr" for rows in ROWS for threads in (1, 2)]
    print("| weight out x in | " + " | ".join(header) + " |")
    print("|---|" + "---|" * len(header))
    with torch.no_grad():
        for out, inp, bias in SHAPES:
            cells = []
            for rows in ROWS:
                for threads in (1, 2):
                    fraction, largest = differing(out, inp, bias, rows, threads)
                    cells.append("=" if largest == 0 else f"{fraction:.0e} / {largest:.4f}")
            print(f"| {out} x {inp}{' +b' if bias else ''} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
