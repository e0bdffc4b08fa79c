"""The order of CoTinyVLA's token stream, shared by training (processor) and inference (engine).

One control step reads::

    episode segment   Instruction: {instruction}\\n <|plan_start|>{PLAN}<|plan_end|>\\n
    frame segment     [Third frame 1]<|vision_start|><|image_pad|>*n<|vision_end|>[Wrist frame 1]... (step 1)
                      ...                                                                 (step F)
    chunk segment     <|proprio|>\\n <|think_start|>{THINK}<|think_end|> <|action_query|>

The episode segment is constant over an episode, so its cache is computed once; frames are interleaved
by time so that each new frame pair can be appended as it arrives; the newest frame pair and the chunk
segment are left when a chunk is due. The stream is not a chat: it uses no chat-template marker
(checkpoints of version 0.1 opened it with Qwen's `<|im_start|>user\\n` and never closed that turn;
`opens_user_turn` keeps that stream for them). Each piece is tokenised on its own, so the ids are the same
whether the stream is built at once (training) or piece by piece (inference). Reasoning targets are
the span contents and their closing delimiters; the opening delimiters are given, never predicted.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from transformers import PreTrainedTokenizerBase

from lerobot_cotinyvla.errors import InputError
from lerobot_cotinyvla.reasoning import ACTION_QUERY_TOKEN, PLAN_END, PLAN_START, PROPRIO_TOKEN, THINK_END, THINK_START

VIEW_MARKER_NAMES = {"third": "Third", "wrist": "Wrist"}


@dataclass
class TokenSegment:
    """Token ids of one segment and which of them are reasoning targets (predicted by the LM loss)."""

    ids: list[int]
    targets: list[bool]

    def __add__(self, other: TokenSegment) -> TokenSegment:
        return TokenSegment(self.ids + other.ids, self.targets + other.targets)


class PromptLayout:
    def __init__(self, tokenizer: PreTrainedTokenizerBase, image_tokens_per_frame: int, opens_user_turn: bool = False):
        self.tokenizer = tokenizer
        self.opens_user_turn = opens_user_turn
        self.image_tokens_per_frame = image_tokens_per_frame
        ids = tokenizer.convert_tokens_to_ids
        self.plan_start_id, self.plan_end_id = ids(PLAN_START), ids(PLAN_END)
        self.think_start_id, self.think_end_id = ids(THINK_START), ids(THINK_END)
        self.proprio_id, self.query_id = ids(PROPRIO_TOKEN), ids(ACTION_QUERY_TOKEN)
        self.image_id = ids("<|image_pad|>")
        self.vision_start_id, self.vision_end_id = ids("<|vision_start|>"), ids("<|vision_end|>")
        unknown = [
            t
            for t, i in [
                (PLAN_START, self.plan_start_id),
                (PROPRIO_TOKEN, self.proprio_id),
                ("<|image_pad|>", self.image_id),
            ]
            if i is None or i == tokenizer.unk_token_id
        ]
        if unknown:
            raise InputError(f"tokenizer lacks the tokens {unknown}; build it with backbone.build_backbone")
        self.newline = self.text("\n")

    def text(self, text: str, *, target: bool = False) -> TokenSegment:
        ids = self.tokenizer.encode(text, add_special_tokens=False)
        return TokenSegment(ids, [target] * len(ids))

    def token(self, token_id: int, *, target: bool = False) -> TokenSegment:
        return TokenSegment([token_id], [target])

    def episode_prefix(self, instruction: str) -> TokenSegment:
        """Episode segment up to the PLAN: what the PLAN is generated from."""
        if not instruction.strip():
            raise InputError("task: the instruction is empty; CoTinyVLA needs a natural-language instruction")
        segment = self.text(f"Instruction: {instruction.strip()}") + self.newline
        return self.text("<|im_start|>user\n") + segment if self.opens_user_turn else segment

    def plan_span(self, plan: str | None, *, target: bool) -> TokenSegment:
        """`<|plan_start|>PLAN<|plan_end|>\\n`; ``plan=None`` gives only the opening delimiter."""
        span = self.token(self.plan_start_id)
        if plan is None:
            return span
        return span + self.text(plan, target=target) + self.token(self.plan_end_id, target=target) + self.newline

    def frame_segment(self, num_steps: int, views: list[str]) -> TokenSegment:
        segment = TokenSegment([], [])
        for step in range(1, num_steps + 1):
            segment = segment + self.frame_step(step, views)
        return segment

    def frame_step(self, step: int, views: list[str]) -> TokenSegment:
        """The frames of history slot ``step`` (1-based), each view behind its marker."""
        image = [self.vision_start_id] + [self.image_id] * self.image_tokens_per_frame + [self.vision_end_id]
        segment = TokenSegment([], [])
        for view in views:
            segment = segment + self.text(f"[{VIEW_MARKER_NAMES[view]} frame {step}]")
            segment = segment + TokenSegment(list(image), [False] * len(image))
        return segment

    def chunk_prefix(self) -> TokenSegment:
        return self.token(self.proprio_id) + self.newline

    def think_span(self, think: str | None, *, target: bool) -> TokenSegment:
        """`<|think_start|>THINK<|think_end|>`; ``think=None`` gives only the opening delimiter."""
        span = self.token(self.think_start_id)
        if think is None:
            return span
        return span + self.text(think, target=target) + self.token(self.think_end_id, target=target)

    def query(self) -> TokenSegment:
        return self.token(self.query_id)

    def mm_token_type_ids(self, ids: torch.Tensor) -> torch.Tensor:
        """Qwen3.5's modality ids (0 text, 1 image) for a stream of ids."""
        return (ids == self.image_id).to(torch.int32)
