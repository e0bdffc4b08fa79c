"""`cotinyvla libero-plus shards / merge`: its arguments and what they run (`libero_plus.py` does the work)."""

from __future__ import annotations

import argparse

from lerobot_cotinyvla.envs.libero import LIBERO_SUITES


def add_libero_plus_command(subcommands) -> None:
    parser = subcommands.add_parser("libero-plus", help="LIBERO-Plus: shard configs for lerobot-eval, merge of shards")
    actions = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    shards = actions.add_parser("shards", help="one lerobot-eval config file per task-id range of a suite")
    shards.add_argument("--suite", required=True, choices=LIBERO_SUITES)
    shards.add_argument("--shards", type=int, required=True, help="number of task-id ranges (processes or machines)")
    shards.add_argument("--out", required=True, help="folder for the shard configs (existing files are refused)")
    shards.add_argument("--image-size", type=int, default=256, help="render size (your training data's)")
    merge = actions.add_parser("merge", help="the shards' eval_info.json files as one run for cotinyvla report")
    merge.add_argument("shard_runs", nargs="+", metavar="SHARD", help="a shard's lerobot-eval output folder")
    merge.add_argument("--out", required=True, help="folder for the merged eval_info.json")
    for action in (shards, merge):
        action.add_argument("--metadata", help="LIBERO-plus's task_classification.json (default: the installed one)")
    parser.set_defaults(run=run_libero_plus)


def run_libero_plus(args: argparse.Namespace) -> None:
    from lerobot_cotinyvla.envs.libero_plus import load_task_metadata, merge_shards, write_shard_configs

    metadata = load_task_metadata(args.metadata)
    if args.action == "shards":
        for path in write_shard_configs(args.suite, args.shards, args.out, metadata, image_size=args.image_size):
            print(f"lerobot-eval --config_path={path} --policy.path=CHECKPOINT --output_dir=OUT/{path.stem}")
    else:
        print(merge_shards(args.shard_runs, args.out, metadata))
