"""`cotinyvla`: the project's own tools (training and evaluation are LeRobot's `lerobot-train` / `lerobot-eval`).

Each verb's arguments and what it runs are written beside the module that does its work (a `*_command.py`
module with `add_*_command` and `run_*`), so a verb changes where its work does; this module only puts the
verbs under one program, in the order `--help` lists them, and prints the project's input errors as one line.
"""

from __future__ import annotations

import argparse

from lerobot_cotinyvla.bench.bench_command import add_bench_command
from lerobot_cotinyvla.data.annotate_command import add_annotate_command
from lerobot_cotinyvla.data.demos_command import add_demos_command
from lerobot_cotinyvla.data.paraphrase_command import add_paraphrase_command
from lerobot_cotinyvla.envs.libero_plus_command import add_libero_plus_command
from lerobot_cotinyvla.envs.robustness_grid_command import add_robustness_grid_command
from lerobot_cotinyvla.errors import InputError
from lerobot_cotinyvla.policy.push_command import add_push_command
from lerobot_cotinyvla.policy.serve_command import add_serve_command
from lerobot_cotinyvla.policy.tiny_backbone_command import add_tiny_backbone_command
from lerobot_cotinyvla.quickstart_command import add_quickstart_command
from lerobot_cotinyvla.report.report_command import add_report_command

VERBS = (
    add_tiny_backbone_command,
    add_demos_command,
    add_annotate_command,
    add_paraphrase_command,
    add_bench_command,
    add_quickstart_command,
    add_report_command,
    add_push_command,
    add_serve_command,
    add_robustness_grid_command,
    add_libero_plus_command,
)


def command_parser() -> argparse.ArgumentParser:
    """`cotinyvla` with every verb: what `main` parses and what the README's commands are checked against."""
    parser = argparse.ArgumentParser(prog="cotinyvla", description=__doc__.partition("\n")[0])
    subcommands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add_command in VERBS:
        add_command(subcommands)
    return parser


def main(argv: list[str] | None = None) -> None:
    parser = command_parser()
    args = parser.parse_args(argv)
    try:
        args.run(args)
    except InputError as error:  # the project's own input checks: say what, no traceback; anything else keeps its
        parser.exit(2, f"cotinyvla {args.command}: error: {error}\n")


if __name__ == "__main__":
    main()
