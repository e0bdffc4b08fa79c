"""`cotinyvla push`: its arguments and what it runs (`hub.py` does the work)."""

from __future__ import annotations

import argparse


def add_push_command(subcommands) -> None:
    parser = subcommands.add_parser("push", help="upload a checkpoint with its backbone files and a model card")
    parser.add_argument("checkpoint", help="a pretrained_model folder (lerobot-train's checkpoints/NNNNNN/...)")
    parser.add_argument("repo_id", help="the Hub model repo, e.g. you/cotinyvla-libero")
    parser.add_argument("--report", help="a `cotinyvla report --out` folder: its tables go into the model card")
    parser.add_argument("--private", action="store_true", help="create the repo private")
    parser.set_defaults(run=run_push)


def run_push(args: argparse.Namespace) -> None:
    from lerobot_cotinyvla.policy.hub import push_checkpoint

    print(push_checkpoint(args.checkpoint, args.repo_id, report_dir=args.report, private=args.private or None))
