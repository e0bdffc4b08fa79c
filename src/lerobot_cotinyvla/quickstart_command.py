"""`cotinyvla quickstart`: its arguments and what it runs (`quickstart.py` does the work)."""

from __future__ import annotations

import argparse


def add_quickstart_command(subcommands) -> None:
    parser = subcommands.add_parser("quickstart", help="the main job offline on CPU: backbone, demos, labels, train")
    parser.add_argument("--output", default="outputs/quickstart")
    parser.add_argument(
        "--suite",
        choices=["libero_goal", "libero_spatial", "libero_object"],
        help="the LIBERO suite (default: quickstart.QUICKSTART_SUITE); in libero_goal, whose tasks share one scene, "
        "each task is also evaluated swapped: from another task's init states, told its own instruction",
    )
    parser.add_argument(
        "--task-ids",
        type=int,
        nargs="+",
        help="the suite's tasks to record and evaluate (default: quickstart.QUICKSTART_TASK_IDS, libero_goal's bowl "
        "to the plate and to the stove)",
    )
    parser.add_argument("--episodes-per-task", type=int, default=2)
    parser.add_argument("--max-steps", type=int, default=250, help="environment steps per recorded episode")
    parser.add_argument("--steps", type=int, default=3600, help="training steps")
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument(
        "--eval-max-steps",
        type=int,
        help="step cap of each closed-loop episode (default: LeRobot's budget for the suite, the TASK_SUITE_MAX_STEPS "
        "of its `libero` env)",
    )
    parser.add_argument("--noisy-repeats", type=int, default=2, help="DART episodes per init state (see demos)")
    parser.add_argument(
        "--held-out-episodes", type=int, default=0, help="also evaluate this many init states per task not recorded"
    )
    parser.add_argument(
        "--model-image-size", type=int, default=64, help="frame size into the model and of the recorded cameras"
    )
    parser.set_defaults(run=run_quickstart)


def run_quickstart(args: argparse.Namespace) -> None:
    from lerobot_cotinyvla.quickstart import quickstart

    quickstart(
        args.output,
        task_ids=args.task_ids,
        episodes_per_task=args.episodes_per_task,
        max_steps=args.max_steps,
        train_steps=args.steps,
        batch_size=args.batch_size,
        eval_max_steps=args.eval_max_steps,
        suite=args.suite,
        noisy_repeats=args.noisy_repeats,
        held_out_episodes=args.held_out_episodes,
        model_image_size=args.model_image_size,
    )
