"""`cotinyvla annotate`: its arguments and what it runs (`annotate.py` does the work)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from lerobot_cotinyvla.errors import InputError
from lerobot_cotinyvla.robot_profiles import PROFILES, GripperOverride, profile_for_dataset


def add_annotate_command(subcommands) -> None:
    parser = subcommands.add_parser("annotate", help="write PLAN/THINK and paraphrase columns into a dataset")
    parser.add_argument("root", help="LeRobotDataset v3 folder")
    parser.add_argument(
        "--teacher",
        choices=["rule", "http"],
        default="rule",
        help="rule: deterministic, offline; http: an OpenAI-compatible VLM endpoint (vLLM, SGLang)",
    )
    parser.add_argument(
        "--robot-type",
        help="the robot's profile (default: meta/info.json's robot_type); one of " + ", ".join(sorted(PROFILES)),
    )
    parser.add_argument(
        "--gripper-index", type=int, help="state entry of the gripper's opening (a robot with no profile)"
    )
    parser.add_argument("--gripper-open-at", type=float, help="opening at or above which the gripper is OPEN")
    parser.add_argument("--gripper-closed-at", type=float, help="opening at or below which the gripper is CLOSED")
    parser.add_argument(
        "--third-person-camera",
        help="camera key the http teacher reads (default: of the dataset's two cameras, the one not named wrist)",
    )
    parser.add_argument("--wrist-camera", help="the wrist camera's key (default: the camera named wrist)")
    parser.add_argument("--base-url", help="e.g. http://localhost:8000/v1")
    parser.add_argument("--model", help="served model name, e.g. Qwen/Qwen3.5-35B-A3B")
    parser.add_argument(
        "--api-key-env",
        default="COTINYVLA_TEACHER_API_KEY",
        help="environment variable holding the API key (never logged)",
    )
    parser.add_argument("--concurrency", type=int, default=8, help="episodes labelled in parallel")
    parser.add_argument("--timeout", type=float, default=120.0, help="seconds per request")
    parser.add_argument("--retries", type=int, default=4, help="retries per request (timeouts, 429, 5xx)")
    parser.add_argument("--reasks", type=int, default=2, help="re-asks after an invalid answer")
    parser.add_argument("--journal", help="resume folder (default: .ROOT.annotation-journal beside the dataset)")
    parser.add_argument(
        "--shard",
        metavar="I/N",
        help="label only episodes with index %% N == I into the journal, write nothing into the dataset",
    )
    parser.add_argument(
        "--merge-journal",
        action="append",
        default=[],
        metavar="DIR",
        help="another shard's journal (e.g. from another machine) to take in first; repeatable",
    )
    parser.add_argument("--chunk-size", type=int, default=8)
    parser.add_argument(
        "--think-every-chunk",
        action="store_true",
        help="rule teacher: a THINK for every chunk instead of 10 per episode (the paper's VLM budget)",
    )
    parser.add_argument("--seed", type=int, default=42, help="paraphrase seed")
    parser.add_argument("--no-paraphrases", action="store_true", help="write PLAN/THINK only")
    parser.add_argument("--paraphrases", help="JSON from `cotinyvla paraphrase --json` (e.g. LLM paraphrases)")
    parser.set_defaults(run=run_annotate)


def run_annotate(args: argparse.Namespace) -> None:
    from lerobot_cotinyvla.data.annotate import annotate, dataset_cameras, dataset_info, rule_labeller, teacher_labeller
    from lerobot_cotinyvla.data.paraphrase import UnparaphrasableError, paraphrases_for

    root = Path(args.root)
    info = dataset_info(root)
    gripper = GripperOverride(args.gripper_index, args.gripper_open_at, args.gripper_closed_at)
    robot = profile_for_dataset(info, args.robot_type, gripper)
    # Only the http teacher reads frames; a camera named for the rule teacher is still checked.
    camera = None
    if args.teacher == "http" or args.third_person_camera or args.wrist_camera:
        camera = dataset_cameras(info["features"], root, args.third_person_camera, args.wrist_camera)[0]
    if args.teacher == "http":
        from lerobot_cotinyvla.data.http_teacher import TeacherEndpoint, VisionLanguageTeacher

        if not args.base_url or not args.model:
            raise SystemExit("--teacher http needs --base-url and --model (the served teacher)")
        if args.think_every_chunk:
            raise SystemExit("--think-every-chunk is for the rule teacher; a VLM teacher labels 10 chunks per episode")
        endpoint = TeacherEndpoint(
            args.base_url,
            args.model,
            api_key_env=args.api_key_env,
            timeout_s=args.timeout,
            max_retries=args.retries,
            max_reasks=args.reasks,
        )
        labeller = teacher_labeller(root, VisionLanguageTeacher(endpoint), args.chunk_size, camera)
    else:
        labeller = rule_labeller(args.chunk_size, every_chunk=args.think_every_chunk)
    if args.paraphrases:
        table = json.loads(Path(args.paraphrases).read_text())["paraphrases"]

        def paraphrases(task: str) -> list[str]:
            if task not in table:
                raise UnparaphrasableError(f"{task!r} is not in {args.paraphrases}")
            return table[task]
    else:
        paraphrases = None if args.no_paraphrases else (lambda task: paraphrases_for(task, seed=args.seed))
    shard = None
    if args.shard:
        try:
            shard = tuple(int(part) for part in args.shard.split("/"))
        except ValueError:
            shard = ()
        if len(shard) != 2:
            raise InputError(f"--shard: expected I/N (e.g. 0/4), got {args.shard!r}")
    count = annotate(
        root,
        labeller,
        journal_dir=args.journal,
        concurrency=args.concurrency,
        paraphrases=paraphrases,
        robot=robot,
        shard=shard,
        merge_journals=args.merge_journal,
    )
    if shard is None:
        print(f"annotated {count} episodes of {root}")
    else:
        print(f"shard {args.shard}: {count} episodes labelled into the journal; run without --shard to write")
