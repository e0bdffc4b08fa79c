"""The paper's closed loop, the baseline `cotinyvla bench` measures our engine against.

When a chunk is due it re-encodes the whole sequence (episode segment with the cached PLAN text, all
frames, proprio) and decodes every reasoning token in its own cached step, which is what greedy
`generate` does. It is a second inference implementation kept for measurement only, apart from the
engine that ships in `policy/inference/`.
"""

from __future__ import annotations

import time
from collections import deque

import torch

from lerobot_cotinyvla.policy.inference.episode_state import frame_at
from lerobot_cotinyvla.policy.inference.interventions import stack_frames
from lerobot_cotinyvla.policy.modeling_cotinyvla import CoTinyVLAPolicy
from lerobot_cotinyvla.policy.processor_cotinyvla import IMAGE_GRID_THW, PIXEL_VALUES
from lerobot_cotinyvla.policy.vla_model import StreamInputs


class StraightforwardLoop:
    """The paper's closed loop: full re-encode when a chunk is due, one decode step per token."""

    def __init__(self, policy: CoTinyVLAPolicy):
        self.model, self.config = policy.model, policy.config
        self.layout = self.model.layout
        self.engine = policy.engine  # used only for its window arithmetic
        self.frames: deque = deque(maxlen=policy.engine.window_steps)
        self.plan_ids: list[int] | None = None
        self.actions: deque = deque()
        self.step = -1
        self.records: list[dict] = []

    def select_action(self, batch: dict) -> torch.Tensor:
        frame = (batch[PIXEL_VALUES][0], batch[IMAGE_GRID_THW][0])
        self.step += 1
        self.frames.extend([frame] * (self.frames.maxlen if not self.frames else 1))
        if not self.actions:
            self.actions.extend(self.chunk(batch["task"][0], batch["observation.state"])[: self.config.n_action_steps])
        return self.actions.popleft()

    def decode(self, ids: list[int], images, state, end_id: int, cap: int) -> tuple[list[int], object, int, int]:
        """Prefill ``ids`` then greedy one token per step: generated ids, cache, next position, passes."""
        inputs = StreamInputs(torch.tensor([ids], device=state.device), None, *images, state)
        positions = self.model.position_ids(inputs)
        hidden, cache = self.model.hidden_states(inputs, position_ids=positions, use_cache=True)
        position, passes, generated = int(positions.max()) + 1, 1, []
        while len(generated) < cap:
            token = int(self.model.reasoning_logits(hidden[:, -1]).argmax(-1))
            if token == end_id:
                break
            generated.append(token)
            hidden, cache, position = self.one_token(token, cache, position)
            passes += 1
        return generated, cache, position, passes

    def one_token(self, token: int, cache, position: int):
        device = self.model.device
        inputs = StreamInputs(torch.tensor([[token]], device=device), None, None, None, None)
        positions = torch.full((3, 1, 1), position, device=device)
        hidden, cache = self.model.hidden_states(inputs, position_ids=positions, past_key_values=cache, use_cache=True)
        return hidden, cache, position + 1

    def chunk(self, instruction: str, state: torch.Tensor) -> torch.Tensor:
        layout, config = self.layout, self.config
        started = time.perf_counter()
        episode = layout.episode_prefix(instruction).ids
        passes = 0
        if config.use_plan:
            episode = episode + [layout.plan_start_id]
            if self.plan_ids is None:
                self.plan_ids, _, _, passes = self.decode(
                    episode, (None, None), state, layout.plan_end_id, config.max_plan_tokens
                )
            episode = episode + self.plan_ids + [layout.plan_end_id] + layout.newline.ids
        window = [frame_at(self.frames, self.step, step) for step in self.engine.window_steps_of(self.step)]
        images = stack_frames(window)
        ids = episode + layout.frame_segment(len(window), config.view_names).ids + layout.chunk_prefix().ids
        think = None
        if config.use_think:
            think, cache, position, think_passes = self.decode(
                ids + [layout.think_start_id], images, state, layout.think_end_id, config.max_think_tokens
            )
            passes += think_passes
            for token in (layout.think_end_id, layout.query_id):
                hidden, cache, position = self.one_token(token, cache, position)
                passes += 1
        else:
            query = torch.tensor([ids + [layout.query_id]], device=state.device)
            hidden, _ = self.model.hidden_states(StreamInputs(query, None, *images, state))
            passes += 1
        actions = self.model.bounded_action_chunk(hidden[:, -1])[0]
        self.records.append({"think_ids": think, "forward_passes": passes, "seconds": time.perf_counter() - started})
        return actions
