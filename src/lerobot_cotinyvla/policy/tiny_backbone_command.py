"""`cotinyvla tiny-backbone`: its arguments and what it runs (`tiny_backbone.py` does the work)."""

from __future__ import annotations

import argparse


def add_tiny_backbone_command(subcommands) -> None:
    parser = subcommands.add_parser("tiny-backbone", help="write a tiny random Qwen3.5 usable as --policy.backbone")
    parser.add_argument("dir", help="folder to write the tiny checkpoint (model, tokenizer, processor) into")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--overwrite", action="store_true", help="replace a tiny backbone this command wrote there")
    parser.set_defaults(run=run_tiny_backbone)


def run_tiny_backbone(args: argparse.Namespace) -> None:
    from lerobot_cotinyvla.policy.tiny_backbone import write_tiny_backbone

    print(write_tiny_backbone(args.dir, seed=args.seed, overwrite=args.overwrite))
