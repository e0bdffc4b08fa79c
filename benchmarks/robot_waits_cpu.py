"""How long a robot waits for CoTinyVLA's chunks: synchronous `lerobot-rollout` against async inference
(`cotinyvla serve` + LeRobot's robot client), on the tests' kinematic SO-101, in one run.

Usage from the repository root:
    PYTHONPATH=src .venv/bin/python benchmarks/robot_waits_cpu.py > benchmarks/results/robot_waits_cpu.md

The checkpoint is the tests' tiny SO-101 CoTinyVLA (tiny backbone, 64x64 frames) with the paper's 8 frames
per view. Each robot action is time-stamped by the robot; its wait is how much later than one control
period (1/30 s) after the previous action it came. In the sync path the control loop stops while a chunk
is computed; in the async path the client asks for the next chunk when half the queue is left and keeps
executing. The per-chunk seconds are those the policy logs (`robot_run.log_chunk`).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
from datetime import date
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from robot_runtime import (  # noqa: E402
    action_times,
    chunk_lines,
    plugin_environment,
    robot_waits,
    run_async,
    run_rollout,
    so101_checkpoint,
    wait_summary,
)

from lerobot_cotinyvla.policy.tiny_backbone import write_tiny_backbone  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--duration", type=float, default=30, help="seconds of lerobot-rollout's control loop")
    parser.add_argument("--actions", type=int, default=200, help="actions the async run executes")
    parser.add_argument("--frames-per-view", type=int, default=8)
    parser.add_argument("--machine", default="2-core CPU shared with one lerobot-train run", help="for the note")
    args = parser.parse_args()
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        backbone = write_tiny_backbone(work / "backbone")
        checkpoint = so101_checkpoint(work / "checkpoint", backbone, frames_per_view=args.frames_per_view)
        env = plugin_environment(work / "site")
        (work / "sync").mkdir()
        (work / "async").mkdir()
        result = run_rollout(checkpoint, work / "sync" / "robot.jsonl", env, duration=args.duration)
        if result.returncode != 0:
            raise SystemExit(result.stderr[-3000:])
        sync_chunks = [seconds for _, seconds, _ in chunk_lines(result.stdout + result.stderr)]
        rows["sync (`lerobot-rollout`)"] = (sync_chunks, action_times(work / "sync" / "robot.jsonl"))
        server_output, _ = run_async(checkpoint, work / "async" / "robot.jsonl", env, actions=args.actions)
        async_chunks = [seconds for _, seconds, _ in chunk_lines(server_output)]
        rows["async (`cotinyvla serve`)"] = (async_chunks, action_times(work / "async" / "robot.jsonl"))

    print(
        f"CPU: {platform.machine()}, {os.cpu_count()} cores, torch threads default; tiny backbone, 64x64 frames, "
        f"{args.frames_per_view} frames per view, 8-action chunks at 30 fps\n"
    )
    print("| path | chunks | actions | chunk median (s) | robot idle per chunk, median (s) | robot idle total (s) |")
    print("|---|---|---|---|---|---|")
    for name, (chunks, times) in rows.items():
        summary = wait_summary(robot_waits(times), chunks)
        print(
            f"| {name} | {summary['chunks']} | {summary['actions']} | {summary['chunk_median_s']:.3f} | "
            f"{summary['idle_per_chunk_median_s']:.3f} | {summary['idle_total_s']:.2f} |"
        )
    print(
        f"\nMeasured {date.today()} on the {args.machine}. Chunks after the first (the PLAN's) only; idle per "
        "chunk sums the lateness of 8 consecutive actions. Async chunks overlap execution: the server computes "
        "one per observation the client sends while half its queue is left, so it logs more chunks than the "
        "robot executes."
    )


if __name__ == "__main__":
    main()
