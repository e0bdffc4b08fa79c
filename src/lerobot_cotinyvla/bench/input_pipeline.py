"""Samples per second of the training input pipeline against the model's step.

A training sample is 8 frames from each of two video streams plus their Qwen3.5 vision patches. The
pipeline is LeRobot's: `LeRobotDataset` decodes the frame windows (in DataLoader workers), then
lerobot-train runs the policy's preprocessor on the collated batch in the main process. This
measures both on a video-encoded LeRobotDataset written here (LIBERO's 256x256 cameras, smooth
moving shapes so that the codec works as on real scenes), the preprocessor stage by stage, and sets
them against the full-size model's step: measured on a GPU when there is one, else from its FLOPs.
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path

import numpy as np
import torch

from lerobot_cotinyvla.envs.libero import LIBERO_FPS, THIRD_PERSON_KEY, WRIST_KEY
from lerobot_cotinyvla.policy.configuration_cotinyvla import CoTinyVLAConfig
from lerobot_cotinyvla.policy.processor_cotinyvla import make_cotinyvla_pre_post_processors

CAMERAS = (THIRD_PERSON_KEY, WRIST_KEY)
# Dense bf16 throughput an H100 SXM sustains on a 0.9B model's matrix products (about 40% of its 989
# TFLOP/s peak): the model-side reference when no GPU is at hand.
H100_SUSTAINED_FLOPS = 0.4 * 989e12


def scene_frame(t: int, size: int, camera: int) -> np.ndarray:
    """A smooth frame: a gradient background and two discs that move with time."""
    y, x = np.mgrid[0:size, 0:size] / size
    frame = np.stack([0.3 + 0.4 * x, 0.3 + 0.3 * y, 0.5 - 0.2 * x * y], axis=-1)
    for k, colour in enumerate(((0.9, 0.1, 0.1), (0.1, 0.2, 0.9))):
        cx = 0.5 + 0.3 * np.cos(0.05 * t + k * 2 + camera)
        cy = 0.5 + 0.3 * np.sin(0.04 * t + k)
        frame[(x - cx) ** 2 + (y - cy) ** 2 < 0.01] = colour
    return (frame * 255).astype(np.uint8)


def write_video_dataset(root: Path, episodes: int = 4, frames: int = 100, size: int = 256) -> Path:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    features = {
        key: {"dtype": "video", "shape": (size, size, 3), "names": ["height", "width", "channels"]} for key in CAMERAS
    }
    features["observation.state"] = {"dtype": "float32", "shape": (8,), "names": None}
    features["action"] = {"dtype": "float32", "shape": (7,), "names": None}
    dataset = LeRobotDataset.create(repo_id="local/input_pipeline", fps=LIBERO_FPS, features=features, root=root)
    rng = np.random.default_rng(0)
    for episode in range(episodes):
        for t in range(frames):
            item = {key: scene_frame(t + 1000 * episode, size, camera) for camera, key in enumerate(CAMERAS)}
            item["observation.state"] = rng.normal(size=8).astype(np.float32)
            item["action"] = rng.uniform(-1, 1, size=7).astype(np.float32)
            item["task"] = "pick up the black bowl next to the ramekin and place it on the plate"
            dataset.add_frame(item)
        dataset.save_episode()
    dataset.finalize()
    return root


def pipeline_config(backbone: str, device: str = "cpu") -> CoTinyVLAConfig:
    from lerobot_cotinyvla.bench.closed_loop import bench_config

    return bench_config("full", "float32", device, backbone)


def dataloader(root: Path, config: CoTinyVLAConfig, workers: int, batch_size: int, seed: int = 0):
    from lerobot.datasets import LeRobotDatasetMetadata
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    meta = LeRobotDatasetMetadata("local/input_pipeline", root=root)
    dataset = LeRobotDataset("local/input_pipeline", root=root, delta_timestamps=resolve_delta_timestamps(config, meta))
    return torch.utils.data.DataLoader(
        dataset,
        batch_size=batch_size,
        shuffle=True,
        num_workers=workers,
        generator=torch.Generator().manual_seed(seed),
        # LeRobot caches open video decoders per process; workers forked from a process that has decoded
        # (here: the dataset's own statistics pass) inherit them and fail. lerobot-train has
        # --dataloader_multiprocessing_context for this.
        multiprocessing_context="forkserver" if workers else None,
    )


def decoding_samples_per_second(root: Path, config: CoTinyVLAConfig, workers: int, batch_size: int, batches: int):
    """Samples/s LeRobot's DataLoader delivers (video decoding of both 8-frame windows, collate)."""
    loader = iter(dataloader(root, config, workers, batch_size))
    next(loader)  # workers start, first files open
    started = time.perf_counter()
    for _ in range(batches):
        next(loader)
    return batches * batch_size / (time.perf_counter() - started)


def preprocessor_stage_seconds(config: CoTinyVLAConfig, batch: dict, repeats: int = 3) -> dict[str, float]:
    """Median seconds per preprocessor step on one collated batch, in pipeline order."""
    stats = {
        "observation.state": {"mean": torch.zeros(config.state_dim), "std": torch.ones(config.state_dim)},
        "action": {"min": -torch.ones(config.action_dim), "max": torch.ones(config.action_dim)},
    }
    preprocessor, _ = make_cotinyvla_pre_post_processors(config, stats)
    times: dict[str, list[float]] = {}
    for _ in range(repeats):
        transition = preprocessor.to_transition(dict(batch))
        for step in preprocessor.steps:
            started = time.perf_counter()
            transition = step(transition)
            if torch.cuda.is_available():  # a step that runs on the GPU is done when its kernels are
                torch.cuda.synchronize()
            times.setdefault(type(step).__name__, []).append(time.perf_counter() - started)
    return {name: statistics.median(values) for name, values in times.items()}


def patching_seconds(config: CoTinyVLAConfig, batch_size: int, repeats: int = 5) -> dict[str, float]:
    """Median seconds to patch a batch's frames: transformers' image processor (the step before) and
    `qwen_vision_patches` (the step now), interleaved in one run so that both see the same machine."""
    from lerobot_cotinyvla.policy.backbone import load_processor
    from lerobot_cotinyvla.policy.processor_cotinyvla import qwen_vision_patches

    processor = load_processor(config.backbone).image_processor
    images = torch.rand(
        batch_size * config.frames_per_view * len(config.camera_keys), 3, config.image_size, config.image_size
    )
    timings: dict[str, list[float]] = {"transformers_processor_s": [], "tensor_ops_s": []}
    for _ in range(repeats):
        started = time.perf_counter()
        processor(images=list(images), do_resize=False, do_rescale=False, return_tensors="pt")
        timings["transformers_processor_s"].append(time.perf_counter() - started)
        started = time.perf_counter()
        qwen_vision_patches(images, processor)
        timings["tensor_ops_s"].append(time.perf_counter() - started)
    return {name: statistics.median(values) for name, values in timings.items()}


def model_step_estimate(config: CoTinyVLAConfig, batch_size: int, reasoning_tokens: int = 96) -> dict:
    """Seconds of one full-size training step at ``batch_size`` on one H100, from FLOPs.

    Per token 2 FLOPs per weight of the matrix products it passes through, forward; 3x that with the
    backward pass, one forward more with gradient checkpointing: 8. The vision encoder sees every
    16x16 patch of the 16 frames; the language model every stream token (the image tokens after the
    2x2 merge, markers, instruction, PLAN/THINK), its tied embedding matrix a lookup, not a product.
    """
    from lerobot_cotinyvla.policy.vla_model import CoTinyVLAModel

    with torch.device("meta"):
        model = CoTinyVLAModel(config)
    vision = sum(p.numel() for p in model.backbone.model.visual.parameters())
    text_model = model.backbone.model.language_model
    text = sum(p.numel() for p in text_model.parameters()) - text_model.embed_tokens.weight.numel()
    frames = config.frames_per_view * len(config.camera_keys)
    patches = frames * (config.image_size // 16) ** 2
    tokens = frames * ((config.image_size // 32) ** 2 + 8) + 40 + reasoning_tokens
    flops = 8 * (vision * patches + text * tokens) * batch_size
    return {
        "vision_parameters": vision,
        "text_parameters_without_embeddings": text,
        "patches_per_sample": patches,
        "tokens_per_sample": tokens,
        "flops_per_step": flops,
        "step_s": flops / H100_SUSTAINED_FLOPS,
    }


def input_pipeline_benchmark(
    backbone: str,
    root: Path,
    workers: tuple[int, ...] = (0, 1, 2),
    batch_size: int = 8,
    batches: int = 4,
    device: str = "cpu",
) -> dict:
    """Decoding samples/s per worker count, preprocessor seconds per stage (its device step moves the
    batch to ``device``), and the model's step."""
    config = pipeline_config(backbone, device)
    decoding = {str(n): decoding_samples_per_second(root, config, n, batch_size, batches) for n in workers}
    batch = next(iter(dataloader(root, config, workers=0, batch_size=batch_size)))
    stages = preprocessor_stage_seconds(config, batch)
    preprocess_s = sum(stages.values())
    model = model_step_estimate(config, batch_size)
    return {
        "batch_size": batch_size,
        "decoding_samples_per_s": decoding,
        "preprocessor_stage_s": stages,
        "patching_s": patching_seconds(config, batch_size),
        "preprocessor_samples_per_s": batch_size / preprocess_s,
        "model_step": model,
        "model_samples_per_s": batch_size / model["step_s"],
    }


def input_pipeline_markdown(result: dict) -> str:
    model = result["model_samples_per_s"]
    lines = [
        f"Batch {result['batch_size']}; full-size model step on one H100 (FLOP estimate): "
        f"{result['model_step']['step_s'] * 1000:.0f} ms, {model:.0f} samples/s.",
        "",
        "| stage | samples/s | model / stage |",
        "|---|---|---|",
    ]
    for workers, rate in result["decoding_samples_per_s"].items():
        lines.append(f"| LeRobotDataset video decoding, {workers} worker(s) | {rate:.1f} | {model / rate:.1f}x |")
    lines.append(
        f"| preprocessor, main process | {result['preprocessor_samples_per_s']:.1f} | "
        f"{model / result['preprocessor_samples_per_s']:.1f}x |"
    )
    lines += ["", "| preprocessor step | ms per batch |", "|---|---|"]
    lines += [f"| {name} | {seconds * 1000:.1f} |" for name, seconds in result["preprocessor_stage_s"].items()]
    before, after = result["patching_s"]["transformers_processor_s"], result["patching_s"]["tensor_ops_s"]
    lines += [
        "",
        f"Patching one batch, interleaved in this run: transformers' image processor {before * 1000:.0f} ms, "
        f"`qwen_vision_patches` {after * 1000:.0f} ms ({before / after:.1f}x).",
    ]
    return "\n".join(lines) + "\n"
