"""`cotinyvla`: the project's own tools (training and evaluation are LeRobot's `lerobot-train` / `lerobot-eval`)."""

from __future__ import annotations

import argparse

from lerobot_cotinyvla.data.annotate_command import add_annotate_command
from lerobot_cotinyvla.envs.libero import LIBERO_SUITES, PROTOCOL_SEED
from lerobot_cotinyvla.errors import InputError


def _tiny_backbone(args: argparse.Namespace) -> None:
    from lerobot_cotinyvla.policy.tiny_backbone import write_tiny_backbone

    print(write_tiny_backbone(args.dir, seed=args.seed, overwrite=args.overwrite))


def _demos(args: argparse.Namespace) -> None:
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
            descent_radius=args.descent_radius, via_tolerance=args.via_tolerance, place_tolerance=args.place_tolerance
        ),
        workers=args.workers,
        fast_render=args.fast_render,
    )
    table = success_table(results)
    print(table)
    if args.report:
        Path(args.report).write_text(table + "\n")


def _paraphrase(args: argparse.Namespace) -> None:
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


def _quickstart(args: argparse.Namespace) -> None:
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


def _report(args: argparse.Namespace) -> None:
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


def _add_commands(subcommands) -> None:
    parser = subcommands.add_parser("tiny-backbone", help="write a tiny random Qwen3.5 usable as --policy.backbone")
    parser.add_argument("dir", help="folder to write the tiny checkpoint (model, tokenizer, processor) into")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--overwrite", action="store_true", help="replace a tiny backbone this command wrote there")
    parser.set_defaults(run=_tiny_backbone)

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
        help="scenes and noise; at the evaluation protocol's seed (7) lerobot-eval replays the recorded scenes",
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
        "--workers", type=int, help="simulator processes recording episodes side by side (default: one per core)"
    )
    parser.add_argument(
        "--fast-render",
        action="store_true",
        help="LIBERO frames without multisampling and reflections, 2.6x faster on a CPU (evaluate with "
        "--env.fast_render=true)",
    )
    parser.add_argument("--report", help="write the per-task success table (markdown) here")
    parser.set_defaults(run=_demos)

    add_annotate_command(subcommands)

    parser = subcommands.add_parser("paraphrase", help="the 800 LIBERO paraphrases and their coverage report")
    parser.add_argument("--seed", type=int, default=42)
    parser.add_argument("--report", help="write the coverage table (markdown) here")
    parser.add_argument("--json", help="write the paraphrases and statistics (JSON) here")
    parser.add_argument("--base-url", help="paraphrase with an LLM behind an OpenAI-compatible endpoint instead")
    parser.add_argument("--model", help="served model name for --base-url")
    parser.add_argument("--api-key-env", default="COTINYVLA_TEACHER_API_KEY")
    parser.set_defaults(run=_paraphrase)

    parser = subcommands.add_parser(
        "bench", help="closed-loop latency against the straightforward path; forward profile"
    )
    parser.add_argument("--model", choices=("tiny", "full"), default="tiny", help="full: Qwen3.5-0.8B, random weights")
    parser.add_argument("--dtype", choices=("float32", "bfloat16"), default="float32")
    parser.add_argument("--device", default="cpu")
    parser.add_argument(
        "--what",
        nargs="+",
        choices=("loop", "profile", "presets", "input"),
        default=["loop", "profile"],
        help="presets: full-size trainable parameters and training memory per preset (one CPU step each); "
        "input: samples/s of the training input pipeline (video decoding, preprocessor) against the model's step",
    )
    parser.add_argument("--chunks", type=int, default=4, help="chunks per episode (the first is the initial one)")
    parser.add_argument("--backbone", help="processor/tokenizer folder (default: a tiny one written to a temp dir)")
    parser.add_argument("--threads", type=int, help="torch CPU threads")
    parser.add_argument(
        "--compile-backend", help="also run the schema engine with compiled generation passes (e.g. inductor)"
    )
    parser.add_argument("--out", default="outputs/bench", help="folder for NAME.json and NAME.md")
    parser.add_argument("--overwrite", action="store_true", help="replace result files of that name in --out")
    parser.add_argument("--name", help="result file name (default MODEL_DTYPE_DEVICE)")
    parser.set_defaults(run=_bench)

    parser = subcommands.add_parser("quickstart", help="the main job offline on CPU: backbone, demos, labels, train")
    parser.add_argument("--output", default="outputs/quickstart")
    parser.add_argument("--suite", default="libero_spatial", choices=["libero_spatial", "libero_object"])
    parser.add_argument(
        "--task-ids",
        type=int,
        nargs="+",
        help="the suite's tasks to record and evaluate (default: quickstart.QUICKSTART_TASK_IDS, libero_spatial's "
        "two chosen in docs/training.md)",
    )
    parser.add_argument("--episodes-per-task", type=int, default=2)
    parser.add_argument("--max-steps", type=int, default=250, help="environment steps per recorded episode")
    parser.add_argument("--steps", type=int, default=3600, help="training steps")
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument(
        "--eval-max-steps",
        type=int,
        default=280,
        help="step cap of each closed-loop episode (LeRobot's budget for libero_spatial and libero_object)",
    )
    parser.add_argument("--noisy-repeats", type=int, default=2, help="DART episodes per init state (see demos)")
    parser.add_argument(
        "--held-out-episodes", type=int, default=0, help="also evaluate this many init states per task not recorded"
    )
    parser.add_argument(
        "--model-image-size", type=int, default=64, help="frame size into the model and of the recorded cameras"
    )
    parser.set_defaults(run=_quickstart)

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
    parser.set_defaults(run=_report)

    parser = subcommands.add_parser("push", help="upload a checkpoint with its backbone files and a model card")
    parser.add_argument("checkpoint", help="a pretrained_model folder (lerobot-train's checkpoints/NNNNNN/...)")
    parser.add_argument("repo_id", help="the Hub model repo, e.g. you/cotinyvla-libero")
    parser.add_argument("--report", help="a `cotinyvla report --out` folder: its tables go into the model card")
    parser.add_argument("--private", action="store_true", help="create the repo private")
    parser.set_defaults(run=_push)

    parser = subcommands.add_parser(
        "robustness-grid", help="one third-person frame per axis and level of the offline robustness suite (PNG)"
    )
    parser.add_argument("--out", required=True, help="the .png to write (an existing file is refused)")
    parser.add_argument("--suite", default="libero_spatial", choices=LIBERO_SUITES)
    parser.add_argument("--task-id", type=int, default=0)
    parser.add_argument("--axes", default="all", help="'all' or a comma list of axes (rows)")
    parser.add_argument("--levels", default="1,3,5", help="comma list of levels 1-5 (columns after the stock frame)")
    parser.add_argument("--size", type=int, default=128, help="render size in pixels")
    parser.set_defaults(run=_robustness_grid)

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
    parser.set_defaults(run=_libero_plus)


def _robustness_grid(args: argparse.Namespace) -> None:
    from lerobot_cotinyvla.envs.robustness_grid import write_robustness_grid

    print(write_robustness_grid(args.out, args.suite, args.task_id, args.axes, args.levels, args.size))


def _push(args: argparse.Namespace) -> None:
    from lerobot_cotinyvla.policy.hub import push_checkpoint

    print(push_checkpoint(args.checkpoint, args.repo_id, report_dir=args.report, private=args.private or None))


def _libero_plus(args: argparse.Namespace) -> None:
    from lerobot_cotinyvla.envs.libero_plus import load_task_metadata, merge_shards, write_shard_configs

    metadata = load_task_metadata(args.metadata)
    if args.action == "shards":
        for path in write_shard_configs(args.suite, args.shards, args.out, metadata, image_size=args.image_size):
            print(f"lerobot-eval --config_path={path} --policy.path=CHECKPOINT --output_dir=OUT/{path.stem}")
    else:
        print(merge_shards(args.shard_runs, args.out, metadata))


def _bench(args: argparse.Namespace) -> None:
    import tempfile
    from pathlib import Path

    from lerobot_cotinyvla.bench.closed_loop import bench_policy, closed_loop_benchmark
    from lerobot_cotinyvla.bench.forward_profile import forward_profile
    from lerobot_cotinyvla.bench.report import check_report_is_new, environment, write_report
    from lerobot_cotinyvla.policy.tiny_backbone import write_tiny_backbone

    name = args.name or f"{args.model}_{args.dtype}_{args.device}"
    check_report_is_new(Path(args.out), name, args.overwrite)  # before minutes of measuring, not after
    scratch = tempfile.TemporaryDirectory(prefix="cotinyvla-bench-")  # removed when the command ends
    backbone = args.backbone or str(write_tiny_backbone(Path(scratch.name) / "tiny-qwen3.5"))
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    report = {"model": args.model, "dtype": args.dtype, "environment": environment()}
    if "loop" in args.what:
        policy = bench_policy(args.model, args.dtype, args.device, backbone)
        report["closed_loop"] = closed_loop_benchmark(policy, chunks=args.chunks, compile_backend=args.compile_backend)
    if "profile" in args.what:
        report["forward_profile"] = forward_profile(
            lambda **kw: bench_policy(args.model, args.dtype, args.device, backbone, **kw)
        )
    if "presets" in args.what:
        from lerobot_cotinyvla.bench.training_presets import training_presets

        report["training_presets"] = training_presets(backbone, measure=True)
    if "input" in args.what:
        from lerobot_cotinyvla.bench.input_pipeline import input_pipeline_benchmark, write_video_dataset

        dataset = write_video_dataset(Path(scratch.name) / "video_dataset")
        report["input_pipeline"] = input_pipeline_benchmark(backbone, dataset, device=args.device)
    for path in write_report(report, Path(args.out), name, overwrite=args.overwrite):
        print(path)
    print(Path(args.out, f"{name}.md").read_text())


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="cotinyvla", description=__doc__)
    subcommands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_commands(subcommands)
    args = parser.parse_args(argv)
    try:
        args.run(args)
    except InputError as error:  # the project's own input checks: say what, no traceback; anything else keeps its
        parser.exit(2, f"cotinyvla {args.command}: error: {error}\n")


if __name__ == "__main__":
    main()
