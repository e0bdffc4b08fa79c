"""`cotinyvla demos`: its arguments and what it runs (`demos.py` does the work)."""

from __future__ import annotations

import argparse

from lerobot_cotinyvla.envs.libero import LIBERO_SUITES, PROTOCOL_SEED


def add_demos_command(subcommands) -> None:
    parser = subcommands.add_parser("demos", help="record scripted-expert episodes into a LeRobotDataset")
    parser.add_argument("root", help="new dataset folder")
    parser.add_argument(
        "--suite",
        default="all",
        choices=["all", *LIBERO_SUITES, "franka_kitchen"],
        help="all: the four LIBERO suites; franka_kitchen: its scripted sub-tasks (state and actions 9-dim)",
    )
    parser.add_argument("--task-ids", type=int, nargs="+", help="default: every pick-and-place task of the suite")
    parser.add_argument("--episodes-per-task", type=int, default=1)
    parser.add_argument("--max-steps", type=int, default=300)
    parser.add_argument("--image-size", type=int, default=256, help="camera resolution (public datasets: 256)")
    parser.add_argument(
        "--seed",
        type=int,
        default=PROTOCOL_SEED,
        help="scenes and noise; at the evaluation protocol's seed (the default, %(default)s) lerobot-eval replays the "
        "recorded scenes",
    )
    parser.add_argument("--keep-failures", action="store_true", help="also keep episodes the expert failed")
    parser.add_argument(
        "--noisy-repeats",
        type=int,
        default=0,
        help="per init state, this many more episodes whose executed actions carry noise (DART); labels stay clean",
    )
    parser.add_argument("--action-noise", type=float, default=0.2, help="std of that noise, in action units")
    parser.add_argument("--descent-radius", type=float, default=0.0, help="LIBERO expert: descend from this far (m)")
    parser.add_argument(
        "--via-tolerance", type=float, help="LIBERO expert: leave via points (hover, lift, carry) this close (m)"
    )
    parser.add_argument(
        "--place-tolerance", type=float, help="LIBERO expert: open the fingers once the object is this close (m)"
    )
    parser.add_argument(
        "--place-min-speed",
        type=float,
        default=0.0,
        help="LIBERO expert: go down onto the target no slower than this (action units) and open at the place height",
    )
    parser.add_argument(
        "--place-hold-steps",
        type=int,
        default=0,
        help="LIBERO expert: stand still this many steps at the place point, fingers closed, before opening",
    )
    parser.add_argument(
        "--workers", type=int, help="simulator processes recording episodes side by side (default: one per core)"
    )
    parser.add_argument(
        "--fast-render",
        action="store_true",
        help="LIBERO frames without multisampling and reflections: env steps 2.47-3.72x faster on a 2-core CPU "
        "(benchmarks/results/libero_render_cpu.md); evaluate with --env.fast_render=true",
    )
    parser.add_argument("--report", help="write the per-task success table (markdown) here")
    parser.set_defaults(run=run_demos)


def run_demos(args: argparse.Namespace) -> None:
    from pathlib import Path

    from lerobot_cotinyvla.data.demos import expert_task_ids, record_demos, success_table
    from lerobot_cotinyvla.data.scripted_expert import ExpertSettings

    suites = LIBERO_SUITES if args.suite == "all" else (args.suite,)
    tasks = [(suite, task_id) for suite in suites for task_id in (args.task_ids or expert_task_ids(suite))]
    results = record_demos(
        args.root,
        tasks,
        episodes_per_task=args.episodes_per_task,
        max_steps=args.max_steps,
        image_size=args.image_size,
        seed=args.seed,
        keep_failures=args.keep_failures,
        noisy_repeats=args.noisy_repeats,
        action_noise=args.action_noise,
        expert=ExpertSettings(
            descent_radius=args.descent_radius,
            via_tolerance=args.via_tolerance,
            place_tolerance=args.place_tolerance,
            place_min_speed=args.place_min_speed,
            place_hold_steps=args.place_hold_steps,
        ),
        workers=args.workers,
        fast_render=args.fast_render,
    )
    table = success_table(results)
    print(table)
    if args.report:
        Path(args.report).write_text(table + "\n")
