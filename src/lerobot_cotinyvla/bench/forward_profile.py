"""The paper's forward-pass profile: one training-stream pass per input configuration (frames per view)."""

from __future__ import annotations

import statistics
import time

import torch

from lerobot_cotinyvla.bench.closed_loop import synthetic_batches
from lerobot_cotinyvla.policy.inference.interventions import stack_frames
from lerobot_cotinyvla.policy.processor_cotinyvla import IMAGE_GRID_THW, PIXEL_VALUES
from lerobot_cotinyvla.policy.vla_model import StreamInputs

# The paper's forward-pass profile: (third-person frames, wrist frames).
INPUT_CONFIGURATIONS = {
    "8+8": ("both", 8),
    "4+4": ("both", 4),
    "8+0": ("third", 8),
    "0+8": ("wrist", 8),
    "1+1": ("both", 1),
}


def forward_profile(make_policy, repeats: int = 3) -> list[dict]:
    """One training-stream forward pass per input configuration: tokens, milliseconds, peak memory."""
    rows = []
    for label, (views, frames) in INPUT_CONFIGURATIONS.items():
        policy = make_policy(views=views, frames_per_view=frames)
        batch = synthetic_batches(policy, 1)[0]
        engine, layout = policy.engine, policy.model.layout
        ids = layout.episode_prefix(batch["task"][0]).ids + layout.frame_segment(frames, policy.config.view_names).ids
        ids += layout.chunk_prefix().ids + layout.query().ids
        pixel_values, image_grid_thw = stack_frames([(batch[PIXEL_VALUES][0], batch[IMAGE_GRID_THW][0])] * frames)
        inputs = StreamInputs(
            torch.tensor([ids], device=engine.device),
            None,
            pixel_values.to(engine.device),
            image_grid_thw.to(engine.device),
            batch["observation.state"].to(engine.device),
        )
        timings = []
        with torch.no_grad():
            for _ in range(repeats + 1):
                if engine.device.type == "cuda":
                    torch.cuda.synchronize()
                    torch.cuda.reset_peak_memory_stats()
                started = time.perf_counter()
                policy.model.hidden_states(inputs)
                if engine.device.type == "cuda":
                    torch.cuda.synchronize()
                timings.append(time.perf_counter() - started)
        peak = torch.cuda.max_memory_allocated() / 2**30 if engine.device.type == "cuda" else None
        rows.append(
            {"input": label, "tokens": len(ids), "forward_ms": 1000 * statistics.median(timings[1:]), "peak_gib": peak}
        )
    return rows
