"""`cotinyvla paraphrase`: its arguments and what it runs (`paraphrase.py` does the work)."""

from __future__ import annotations

import argparse


def add_paraphrase_command(subcommands) -> None:
    parser = subcommands.add_parser("paraphrase", help="the 800 LIBERO paraphrases and their coverage report")
    parser.add_argument("--seed", type=int, default=42)
    parser.add_argument("--report", help="write the coverage table (markdown) here")
    parser.add_argument("--json", help="write the paraphrases and statistics (JSON) here")
    parser.add_argument("--base-url", help="paraphrase with an LLM behind an OpenAI-compatible endpoint instead")
    parser.add_argument("--model", help="served model name for --base-url")
    parser.add_argument("--api-key-env", default="COTINYVLA_TEACHER_API_KEY")
    parser.set_defaults(run=run_paraphrase)


def run_paraphrase(args: argparse.Namespace) -> None:
    import json
    from dataclasses import asdict
    from pathlib import Path

    from lerobot_cotinyvla.data.paraphrase import (
        PARAPHRASES_PER_INSTRUCTION,
        coverage,
        coverage_markdown,
        coverage_total,
        libero_instructions,
        paraphrase_set,
    )

    instructions = libero_instructions()
    if args.base_url:
        from lerobot_cotinyvla.data.http_teacher import TeacherEndpoint, VisionLanguageTeacher

        teacher = VisionLanguageTeacher(TeacherEndpoint(args.base_url, args.model, api_key_env=args.api_key_env))
        sets = {i: teacher.paraphrase(i, PARAPHRASES_PER_INSTRUCTION) for i in instructions}
    else:
        sets = paraphrase_set(instructions, seed=args.seed)
    rows = [coverage(instruction, paraphrases) for instruction, paraphrases in sets.items()]
    table = coverage_markdown(rows)
    print(table)
    if args.report:
        Path(args.report).write_text(table + "\n")
    if args.json:
        Path(args.json).write_text(
            json.dumps({"paraphrases": sets, "coverage": [asdict(r) for r in [*rows, coverage_total(rows)]]}, indent=2)
        )
