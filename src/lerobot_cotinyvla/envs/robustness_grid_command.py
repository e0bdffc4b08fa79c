"""`cotinyvla robustness-grid`: its arguments and what it runs (`robustness_grid.py` does the work)."""

from __future__ import annotations

import argparse

from lerobot_cotinyvla.envs.libero import LIBERO_SUITES


def add_robustness_grid_command(subcommands) -> None:
    parser = subcommands.add_parser(
        "robustness-grid", help="one third-person frame per axis and level of the offline robustness suite (PNG)"
    )
    parser.add_argument("--out", required=True, help="the .png to write (an existing file is refused)")
    parser.add_argument("--suite", default="libero_spatial", choices=LIBERO_SUITES)
    parser.add_argument("--task-id", type=int, default=0)
    parser.add_argument("--axes", default="all", help="'all' or a comma list of axes (rows)")
    parser.add_argument("--levels", default="1,3,5", help="comma list of levels 1-5 (columns after the stock frame)")
    parser.add_argument("--size", type=int, default=128, help="render size in pixels")
    parser.set_defaults(run=run_robustness_grid)


def run_robustness_grid(args: argparse.Namespace) -> None:
    from lerobot_cotinyvla.envs.robustness_grid import write_robustness_grid

    print(write_robustness_grid(args.out, args.suite, args.task_id, args.axes, args.levels, args.size))
