"""Training step of the CPU preset's tiny model with and without flushing denormal floats, in one run.

Usage from the repository root:
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/denormals_cpu.py > benchmarks/results/denormals_cpu.md

The Gated DeltaNet layers' delta rule solves unit lower-triangular systems whose solutions hold float32
values below 1.2e-38 (denormals), which x86 CPUs compute with slow microcode. Each row times the same
steps (forward, backward, AdamW) of the quickstart's model (the tiny backbone, `quickstart.CPU_PRESET`'s
frames and heads, 64x64 frames) with flush-to-zero off and on, interleaved, and gives the ratio.
"""

from __future__ import annotations

import argparse
import platform
import tempfile
import time

import torch

from lerobot_cotinyvla.bench.closed_loop import bench_config
from lerobot_cotinyvla.bench.training_presets import training_batch
from lerobot_cotinyvla.policy.modeling_cotinyvla import CoTinyVLAPolicy
from lerobot_cotinyvla.policy.tiny_backbone import write_tiny_backbone


def step_seconds(policy, optimizer, batch, flush: bool, steps: int) -> float:
    torch.set_flush_denormal(flush)
    started = time.perf_counter()
    for _ in range(steps):
        loss, _ = policy.forward(batch)
        loss.backward()
        optimizer.step()
        optimizer.zero_grad()
    return (time.perf_counter() - started) / steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--steps", type=int, default=10, help="steps per timing")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved off/on timings")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        backbone = write_tiny_backbone(f"{tmp}/backbone")
        config = bench_config(
            "tiny", "float32", "cpu", str(backbone), image_size=64, frames_per_view=1,
            proprio_hidden_dim=256, action_head_hidden_dim=256, paraphrase_prob=0.0, flush_cpu_denormals=False,
        )  # fmt: skip
        policy = CoTinyVLAPolicy(config).train()
        optimizer = config.get_optimizer_preset().build(policy.get_optim_params())
        batch = training_batch(policy, args.batch_size)
        step_seconds(policy, optimizer, batch, False, 2)  # warm-up
        rows = []
        for _ in range(args.rounds):
            rows.append(
                (
                    step_seconds(policy, optimizer, batch, False, args.steps),
                    step_seconds(policy, optimizer, batch, True, args.steps),
                )
            )
    print(f"CPU: {platform.processor() or platform.machine()}, {torch.get_num_threads()} compute thread(s), "
          f"batch {args.batch_size}, {args.steps} steps per timing\n")  # fmt: skip
    print("| round | denormals kept (s/step) | flushed (s/step) | ratio |")
    print("|---|---|---|---|")
    for index, (kept, flushed) in enumerate(rows, 1):
        print(f"| {index} | {kept:.3f} | {flushed:.3f} | {kept / flushed:.2f}x |")


if __name__ == "__main__":
    main()
