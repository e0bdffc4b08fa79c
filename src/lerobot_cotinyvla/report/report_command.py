"""`cotinyvla report`: its arguments and what it runs (`report.py` computes, `files.py` writes)."""

from __future__ import annotations

import argparse

from lerobot_cotinyvla.errors import InputError


def add_report_command(subcommands) -> None:
    parser = subcommands.add_parser(
        "report", help="success with Wilson intervals, margins over the paper's LIBERO table, paired McNemar"
    )
    parser.add_argument("runs", nargs="+", metavar="RUN", help="lerobot-eval output folder or its eval_info.json")
    parser.add_argument(
        "--out", required=True, help="folder for report.md/.csv/.json and the chart (kept if it exists)"
    )
    parser.add_argument(
        "--paired",
        nargs=2,
        metavar=("REFERENCE", "INTERVENTION"),
        help="two of the RUNs on the same episodes: discordant counts and the exact McNemar p-value",
    )
    parser.add_argument(
        "--baselines", nargs="+", metavar="NAME", help="methods of the paper's LIBERO table (default: all)"
    )
    parser.add_argument("--forward-profile", help="cotinyvla bench --what profile JSON: forward time per input")
    parser.add_argument(
        "--input-config", nargs="+", metavar="RUN=CONFIG", help="each RUN's input configuration (8+8, 4+4, 8+0, ...)"
    )
    parser.set_defaults(run=run_report)


def run_report(args: argparse.Namespace) -> None:
    from lerobot_cotinyvla.report.files import write_report
    from lerobot_cotinyvla.report.report import build_report

    configs = {}
    for item in args.input_config or []:
        run, _, config = item.rpartition("=")
        if not run:
            raise InputError(f"--input-config: expected RUN=CONFIG (e.g. outputs/eval/four_frames=4+4), got {item!r}")
        configs[run] = config
    report = build_report(
        args.runs,
        paired=args.paired,
        baselines=args.baselines,
        forward_profile=args.forward_profile,
        input_configs=configs or None,
    )
    paths = write_report(report, args.out)
    print(paths[0].read_text())  # report.md
    for path in paths:
        print(path)
