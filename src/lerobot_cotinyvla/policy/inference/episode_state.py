"""What the engine keeps per environment between calls: frames, the cached prefix, the next window."""

from __future__ import annotations

import copy
from collections import deque
from dataclasses import dataclass, field

from transformers.cache_utils import Cache

from lerobot_cotinyvla.policy.inference.interventions import Frame
from lerobot_cotinyvla.policy.inference.records import ChunkRecord


@dataclass
class Stream:
    """A cached token stream: the backbone cache, the next free rotary position, the tokens it holds."""

    cache: Cache | None = None  # None: a dynamic cache, made by the first pass
    next_position: int = 0
    tokens: int = 0

    def copy(self) -> Stream:
        """An independent copy: a cached episode prefix stays intact while a chunk extends its copy."""
        return Stream(copy.deepcopy(self.cache), self.next_position, self.tokens)


@dataclass
class PendingWindow:
    """The stream of the chunk due at ``due_step``: the prefix plus the frame pairs fed so far."""

    due_step: int
    stream: Stream | None = None  # a copy of the episode prefix, made on the first step it is fed
    frames_fed: int = 0


@dataclass
class EpisodeState:
    """Everything one environment's episode carries between calls."""

    frames: deque[Frame]  # one per environment step, newest last
    step: int = -1  # the newest observed environment step
    task: str | None = None  # the task string the prefix was built for
    instruction: str | None = None  # the instruction in the stream (the task, or its intervention)
    prefix: Stream | None = None  # episode segment with its PLAN
    plan_ids: list[int] | None = None
    plan_text: str | None = None
    plan_steps: int | None = None  # subgoals of a PLAN that parses
    plan_malformed: bool = False
    next_window: PendingWindow | None = None
    streamed_frame_seconds: float = 0.0
    actions: deque = field(default_factory=deque)
    chunks: list[ChunkRecord] = field(default_factory=list)


def frame_at(frames: deque[Frame], newest_step: int, step: int) -> Frame:
    """The frame of environment ``step`` in a window whose last frame is from ``newest_step``."""
    return frames[len(frames) - 1 - (newest_step - step)]
