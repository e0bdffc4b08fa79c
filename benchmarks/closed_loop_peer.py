"""LeRobot's ACT beside CoTinyVLA's CPU preset on one recording, through the same closed-loop protocol.

Both policies train with `lerobot-train` on a quickstart recording (libero_spatial tasks 0 and 2, the
quickstart's default when `benchmarks/results/closed_loop_peer_cpu.md` was measured; init states 0 and 1, two
DART repeats each, 64x64 cameras) and every saved checkpoint runs LeRobot's
`eval_policy_all` on `--env.type=cotinyvla_libero` (`closed_loop_evaluation.evaluate_checkpoint`, what
`lerobot-eval` runs) from init states 0-1 (trained on) and 2-3 (never recorded), with the quickstart's
step cap (LeRobot's) and fast renderer. CoTinyVLA trains as the quickstart does (`quickstart.train_command`); ACT
with LeRobot's defaults but from scratch (no ImageNet ResNet18, which cannot be downloaded here), chunk 50,
learning rate 1e-4 for the transformer and the backbone, one compute thread like the quickstart. Wall
time is that of the training process until the checkpoint folder was written, start-up included.

    .venv/bin/python benchmarks/closed_loop_peer.py OUT [--quickstart QUICKSTART_OUTPUT]
        [--cotinyvla-steps 1800 3600] [--act-steps 750 1500]
    # a dry run: --cotinyvla-steps 2 4 --act-steps 2 4 --eval-max-steps 9

``--quickstart`` reuses the `dataset/` and `backbone/` of `cotinyvla quickstart --suite libero_spatial --task-ids 0 2`
(its recording checked to be that one); without it the quickstart's first three steps make both in OUT.
Writes ``OUT/closed_loop_peer_cpu.md`` (copy it to benchmarks/results/) and one folder per run.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from lerobot_cotinyvla.closed_loop_evaluation import evaluate_checkpoint
from lerobot_cotinyvla.data.demos import check_recording_matches
from lerobot_cotinyvla.quickstart import (
    prepare_quickstart_data,
    quickstart_recording,
    run_training,
    train_command,
)

# The quickstart's defaults (`cotinyvla quickstart --help`) on the tasks of the measured run, and two held-out init
# states per task.
SUITE, TASK_IDS = "libero_spatial", [0, 2]
EPISODES_TRAINED, EPISODES_HELD_OUT, RECORDED_STEPS, NOISY_REPEATS = 2, 2, 250, 2
IMAGE_SIZE, BATCH_SIZE = 64, 8
RECORDING = (SUITE, TASK_IDS, EPISODES_TRAINED, RECORDED_STEPS, NOISY_REPEATS, IMAGE_SIZE)


def act_command(dataset: Path, output: Path, steps: list[int]) -> list[str]:
    lerobot_train = Path(sys.executable).with_name("lerobot-train")
    return [
        str(lerobot_train),
        "--policy.type=act",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        "--policy.pretrained_backbone_weights=null",
        "--policy.chunk_size=50",
        "--policy.n_action_steps=50",
        "--policy.optimizer_lr=1e-4",
        "--policy.optimizer_lr_backbone=1e-4",
        "--dataset.repo_id=local/cotinyvla_libero_demos",
        f"--dataset.root={dataset}",
        f"--steps={max(steps)}",
        f"--batch_size={BATCH_SIZE}",
        f"--save_freq={steps[0]}",
        "--log_freq=10",
        "--num_workers=1",
        "--trackio.enable=false",
        f"--output_dir={output}",
    ]


def evaluate_run(name: str, output: Path, started: float, steps: list[int], out: Path, cap: int | None) -> list[dict]:
    rows = []
    for step in steps:
        checkpoint = output / "checkpoints" / f"{step:06d}" / "pretrained_model"
        minutes = (checkpoint.stat().st_mtime - started) / 60
        result = evaluate_checkpoint(
            checkpoint,
            out / f"eval_{output.name.removeprefix('train_')}_{step}",
            suite=SUITE,
            task_ids=TASK_IDS,
            episodes_per_task=EPISODES_TRAINED + EPISODES_HELD_OUT,
            episode_length=cap,
            image_size=IMAGE_SIZE,
            trained_init_states=EPISODES_TRAINED,
            fast_render=True,
        )
        split = result.split()
        trained, held_out = split["training init states"], split["held-out init states"]
        rows.append(
            {
                "policy": name,
                "steps": step,
                "minutes": round(minutes, 1),
                "trained": f"{sum(e.success for e in trained)}/{len(trained)}",
                "held_out": f"{sum(e.success for e in held_out)}/{len(held_out)}",
            }
        )
        print(rows[-1], flush=True)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--quickstart", type=Path, help="a default `cotinyvla quickstart` output folder to reuse")
    parser.add_argument("--cotinyvla-steps", type=int, nargs="+", default=[1800, 3600])
    parser.add_argument("--act-steps", type=int, nargs="+", default=[750, 1500])
    parser.add_argument(
        "--eval-max-steps", type=int, help="step cap (default: LeRobot's for libero_spatial, its TASK_SUITE_MAX_STEPS)"
    )
    args = parser.parse_args()
    if args.out.exists():
        parser.error(f"{args.out} exists; choose a new folder")
    args.out.mkdir(parents=True)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    if args.quickstart:
        dataset, backbone = args.quickstart / "dataset", args.quickstart / "backbone"
        check_recording_matches(dataset, quickstart_recording(*RECORDING))
    else:
        backbone, dataset = prepare_quickstart_data(args.out / "quickstart", *RECORDING)
    cotinyvla, act = args.out / "train_cotinyvla", args.out / "train_act"
    runs = [
        (
            "CoTinyVLA CPU preset",
            cotinyvla,
            train_command(
                backbone, dataset, cotinyvla, max(args.cotinyvla_steps), BATCH_SIZE, IMAGE_SIZE, args.cotinyvla_steps[0]
            ),
            args.cotinyvla_steps,
        ),
        ("ACT", act, act_command(dataset, act, args.act_steps), args.act_steps),
    ]
    rows = []
    for name, output, command, steps in runs:
        started = time.time()  # the checkpoint folders' mtimes give the wall time to each
        run_training(command, args.out / f"{output.name}.log")
        rows += evaluate_run(name, output, started, steps, args.out, args.eval_max_steps)
    (args.out / "closed_loop_peer.json").write_text(json.dumps(rows, indent=2) + "\n")
    lines = [
        "| policy | training steps | training minutes | training init states (0, 1) | held-out init states (2, 3) |",
        "|---|---|---|---|---|",
        *(f"| {r['policy']} | {r['steps']} | {r['minutes']} | {r['trained']} | {r['held_out']} |" for r in rows),
    ]
    (args.out / "closed_loop_peer_cpu.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
