"""`cotinyvla bench`: its arguments and what it runs (`closed_loop.py`, `forward_profile.py`, `training_presets.py`
and `input_pipeline.py` measure, `report.py` writes)."""

from __future__ import annotations

import argparse


def add_bench_command(subcommands) -> None:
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
    parser.set_defaults(run=run_bench)


def run_bench(args: argparse.Namespace) -> None:
    import tempfile
    from pathlib import Path

    from lerobot_cotinyvla.bench.closed_loop import bench_policy, closed_loop_benchmark
    from lerobot_cotinyvla.bench.forward_profile import forward_profile
    from lerobot_cotinyvla.bench.report import check_report_is_new, environment, write_report
    from lerobot_cotinyvla.policy.tiny_backbone import write_tiny_backbone

    name = args.name or f"{args.model}_{args.dtype}_{args.device}"
    check_report_is_new(Path(args.out), name, args.overwrite)  # before minutes of measuring, not after
    with tempfile.TemporaryDirectory(prefix="cotinyvla-bench-") as scratch:  # removed when the command ends
        backbone = args.backbone or str(write_tiny_backbone(Path(scratch) / "tiny-qwen3.5"))
        if args.threads:
            import torch

            torch.set_num_threads(args.threads)
        report = {"model": args.model, "dtype": args.dtype, "environment": environment()}
        if "loop" in args.what:
            policy = bench_policy(args.model, args.dtype, args.device, backbone)
            report["closed_loop"] = closed_loop_benchmark(
                policy, chunks=args.chunks, compile_backend=args.compile_backend
            )
        if "profile" in args.what:
            report["forward_profile"] = forward_profile(
                lambda **kw: bench_policy(args.model, args.dtype, args.device, backbone, **kw)
            )
        if "presets" in args.what:
            from lerobot_cotinyvla.bench.training_presets import training_presets

            report["training_presets"] = training_presets(backbone, measure=True)
        if "input" in args.what:
            from lerobot_cotinyvla.bench.input_pipeline import input_pipeline_benchmark, write_video_dataset

            dataset = write_video_dataset(Path(scratch) / "video_dataset")
            report["input_pipeline"] = input_pipeline_benchmark(backbone, dataset, device=args.device)
    for path in write_report(report, Path(args.out), name, overwrite=args.overwrite):
        print(path)
    print(Path(args.out, f"{name}.md").read_text())
