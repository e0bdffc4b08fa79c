"""What the closed-loop engine records per chunk, and the timer that measures its stages.

`ChunkRecord` is what logs, `policy.inference_summary()` and evaluation reports read; it is kept
apart from the engine so that readers of the records need not import the engine's caches.
"""

from __future__ import annotations

import statistics
import time
from collections import defaultdict
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass

import torch

STAGES = ("preprocessing", "plan", "vision_language", "generation", "projector", "action_head")


@dataclass
class ChunkRecord:
    """What the policy produced for one chunk, and what it cost, for logs and reports.

    ``stage_seconds``: host-side preparation ("preprocessing"), the episode prefix with its PLAN
    ("plan", first chunk only), the forward pass of the frames that arrived with this observation and
    the chunk segment ("vision_language", which contains the "projector"), THINK decoding
    ("generation": the passes after the first, and every logits projection) and the "action_head".
    ``forward_passes`` counts the passes made when the chunk was due (PLAN included on the first
    chunk). ``streamed_frame_seconds`` is the frame ingestion done in the steps before the chunk was
    due, while the previous chunk executed. ``step`` is the environment step of the observation the
    chunk was computed from (0: the first observation of the episode). ``instruction``: the text the
    episode prefix, and so the PLAN, was conditioned on (the task, after any test-time intervention).
    """

    step: int
    plan: str | None
    think: str | None
    think_ids: list[int] | None
    generated_tokens: int
    forward_passes: int
    truncated: bool
    malformed: bool
    initial: bool
    seconds: float
    stage_seconds: dict[str, float]
    streamed_frame_seconds: float
    peak_memory_bytes: int | None
    instruction: str | None = None


def summarize_chunks(episodes: list[list[ChunkRecord]]) -> dict:
    """Totals and medians over the chunks of some episodes: what an evaluation report needs."""
    chunks = [chunk for episode in episodes for chunk in episode]
    steady = [chunk for chunk in chunks if not chunk.initial]
    initial = [chunk for chunk in chunks if chunk.initial]

    def median(values: list[float]) -> float | None:
        return statistics.median(values) if values else None

    return {
        "episodes": len(episodes),
        "chunks": len(chunks),
        "truncated_spans": sum(chunk.truncated for chunk in chunks),
        "malformed_spans": sum(chunk.malformed for chunk in chunks),
        "initial_chunk_median_s": median([chunk.seconds for chunk in initial]),
        "steady_chunk_median_s": median([chunk.seconds for chunk in steady]),
        "generated_tokens_per_chunk": median([chunk.generated_tokens for chunk in steady]),
        "forward_passes_per_chunk": median([chunk.forward_passes for chunk in steady]),
        "stage_median_s": {name: median([chunk.stage_seconds[name] for chunk in steady]) for name in STAGES},
        "peak_memory_bytes": max((chunk.peak_memory_bytes or 0 for chunk in chunks), default=0) or None,
    }


class StageTimer:
    """Seconds per stage of one chunk (synchronising the GPU at stage boundaries)."""

    def __init__(self, device: torch.device):
        self.device = device
        self.seconds: dict[str, float] = defaultdict(float)

    @contextmanager
    def stage(self, name: str):
        self.sync()
        started = time.perf_counter()
        try:
            yield
        finally:
            self.sync()
            self.seconds[name] += time.perf_counter() - started

    def sync(self) -> None:
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)


# An evaluation env that records episodes in this process (`eval/episode_records.py`) listens here for
# the chunks the policy computes: the env knows the episode (task, init state, success), the policy
# its reasoning, and neither holds the other.
_chunk_listeners: list[Callable[[int, ChunkRecord], None]] = []


def listen_to_chunks(listener: Callable[[int, ChunkRecord], None]) -> Callable[[], None]:
    """Call ``listener(env_index, record)`` for every chunk computed in this process; returns the remover."""
    _chunk_listeners.append(listener)
    return lambda: _chunk_listeners.remove(listener)


def publish_chunk(env_index: int, record: ChunkRecord) -> None:
    for listener in _chunk_listeners:
        listener(env_index, record)
