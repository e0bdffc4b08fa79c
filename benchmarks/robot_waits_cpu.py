"""How long a robot waits for CoTinyVLA's chunks: `lerobot-rollout` with sync inference against remote inference
(`cotinyvla serve`, LeRobot's policy server, on localhost), on the tests' kinematic SO-101, in one run.

Usage from the repository root:
    PYTHONPATH=src .venv/bin/python benchmarks/robot_waits_cpu.py > benchmarks/results/robot_waits_cpu.md

The checkpoint is the tests' tiny SO-101 CoTinyVLA (tiny backbone, 64x64 frames) with the paper's 8 frames
per view. Each robot action is time-stamped by the robot; its wait is how much later than one control
period after the previous action it came. In the sync path the control loop stops while a chunk is
computed; in the remote path the rollout asks for the next chunk while the last one still plays
(`--inference.refill_seconds`, LeRobot's default) and keeps executing. The per-chunk seconds are those the
policy logs (`robot_run.log_chunk`); the server's warmup chunks are left out. LeRobot 0.7.1 ends a remote
session ("Invalid RTC delay") once a chunk's turnaround exceeds the chunk's 8 actions at --fps.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
from datetime import date
from pathlib import Path

# The tests' robot runtime, `tests.support.robot_runtime`: the repository root goes first, ahead of the
# `tests` package draccus installs into site-packages.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from lerobot_cotinyvla.policy.tiny_backbone import write_tiny_backbone  # noqa: E402
from tests.support.robot_runtime import (  # noqa: E402
    TASK,
    action_times,
    chunk_lines,
    plugin_environment,
    policy_server,
    robot_waits,
    run_remote_rollout,
    run_rollout,
    so101_checkpoint,
    wait_summary,
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--duration", type=float, default=30, help="seconds of the sync control loop")
    parser.add_argument("--actions", type=int, default=200, help="actions the remote run executes")
    parser.add_argument("--fps", type=float, default=30, help="the control rate of both runs")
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
        (work / "remote").mkdir()
        record = work / "sync" / "robot.jsonl"
        flags = ["--policy.predict_reasoning=true"]  # the chunk log
        result = run_rollout(checkpoint, record, env, duration=args.duration, fps=args.fps, flags=flags)
        if result.returncode != 0:
            raise SystemExit(result.stderr[-3000:])
        sync_chunks = [seconds for _, seconds, _ in chunk_lines(result.stdout + result.stderr)]
        rows["sync (`lerobot-rollout`)"] = (sync_chunks, action_times(record))
        record, log = work / "remote" / "robot.jsonl", work / "remote" / "server.log"
        with policy_server(checkpoint, log, env, fps=args.fps) as port:
            result = run_remote_rollout(port, record, env, actions=args.actions, fps=args.fps)
        if len(action_times(record)) < args.actions:
            raise SystemExit(result.stdout[-3000:])
        remote_chunks = [seconds for _, seconds, task in chunk_lines(log.read_text()) if task == repr(TASK)]
        rows["remote (`cotinyvla serve`)"] = (remote_chunks, action_times(record))

    print(
        f"CPU: {platform.machine()}, {os.cpu_count()} cores, torch threads default; tiny backbone, 64x64 frames, "
        f"{args.frames_per_view} frames per view, 8-action chunks at {args.fps:g} fps\n"
    )
    print("| path | chunks | actions | chunk median (s) | robot idle per chunk, median (s) | robot idle total (s) |")
    print("|---|---|---|---|---|---|")
    for name, (chunks, times) in rows.items():
        summary = wait_summary(robot_waits(times, args.fps), chunks)
        print(
            f"| {name} | {summary['chunks']} | {summary['actions']} | {summary['chunk_median_s']:.3f} | "
            f"{summary['idle_per_chunk_median_s']:.3f} | {summary['idle_total_s']:.2f} |"
        )
    print(
        f"\nMeasured {date.today()} on the {args.machine}. Chunks after the first (the PLAN's) only; idle per "
        "chunk sums the lateness of 8 consecutive actions. Remote chunks overlap execution: the rollout asks for "
        "one whenever less than its refill time of actions is left, so the server may compute more chunks than "
        "the robot executes."
    )


if __name__ == "__main__":
    main()
