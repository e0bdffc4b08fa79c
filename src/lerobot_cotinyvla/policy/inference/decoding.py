"""Greedy decoding of the reasoning spans over a cached stream, free or under the THINK schema.

Decoding writes tokens to a `StreamCursor`, which feeds them to the backbone only when the next
decision needs logits. Tokens that follow from the schema (template text, the rest of a choice once
its first token decides it, closing delimiters) are therefore fed together, in one forward pass with
the token that precedes the next decision.

Under the schema a THINK is::

    Phase: step {k}:{phase slot}\\nGripper: {OPEN|CLOSED|PARTIALLY_CLOSED}\\nNext:{next slot}

``k`` is one of the PLAN's step numbers and the gripper one of its three values: each is a choice
among token sequences, tokenised together with the template around it exactly as training tokenises
a whole THINK. A slot is free text on one line: its first token starts a word (the space after the
colon), it ends where the model emits a newline or `<|think_end|>`, or at its token cap.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

from lerobot_cotinyvla.policy.prompt_layout import PromptLayout
from lerobot_cotinyvla.reasoning import GripperState

# Step numbers a Phase may take when the PLAN is missing or does not parse.
UNPLANNED_STEP_CHOICES = 9


class StreamCursor:
    """Tokens written to a cached stream; fed to the model (one forward) when logits are needed."""

    def __init__(
        self,
        advance: Callable[[list[int]], torch.Tensor],
        logits: Callable[[torch.Tensor, torch.Tensor | None], torch.Tensor],
    ):
        self._advance = advance  # feeds ids, returns the hidden state (1, H) after the last one
        self._logits = logits
        self.pending: list[int] = []
        self.written: list[int] = []
        self.forward_passes = 0

    def write(self, ids: list[int]) -> None:
        self.pending.extend(ids)
        self.written.extend(ids)

    def flush(self) -> torch.Tensor:
        """Feed what is pending; the hidden state (1, H) after it."""
        hidden = self._advance(self.pending)
        self.pending = []
        self.forward_passes += 1
        return hidden

    def next_logits(self, token_ids: list[int] | None = None) -> torch.Tensor:
        """Logits after the pending tokens: over the vocabulary, or over ``token_ids`` only (cheaper)."""
        hidden = self.flush()
        ids = None if token_ids is None else torch.tensor(token_ids, device=hidden.device)
        return self._logits(hidden, ids)[0].float()


@dataclass
class Span:
    ids: list[int]  # the span's contents, without its delimiters
    truncated: bool


def greedy_span(cursor: StreamCursor, end_id: int, cap: int) -> Span:
    """Free greedy decoding until ``end_id`` (not written) or ``cap`` tokens."""
    ids: list[int] = []
    while len(ids) < cap:
        token = int(cursor.next_logits().argmax())
        if token == end_id:
            return Span(ids, truncated=False)
        ids.append(token)
        cursor.write([token])
    return Span(ids, truncated=True)


class SchemaThinkDecoder:
    """Greedy THINK decoding that parses by construction."""

    def __init__(self, layout: PromptLayout, slot_cap: int):
        self.layout = layout
        self.slot_cap = slot_cap
        encode = layout.text
        self.gripper_choices = [encode(f"\nGripper: {g.value}\nNext:").ids for g in GripperState]
        self._masks: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None
        self._step_choices: dict[int, list[list[int]]] = {}

    def step_choices(self, num_plan_steps: int | None) -> list[list[int]]:
        steps = num_plan_steps or UNPLANNED_STEP_CHOICES
        if steps not in self._step_choices:
            self._step_choices[steps] = [self.layout.text(f"Phase: step {k}:").ids for k in range(1, steps + 1)]
        return self._step_choices[steps]

    def decode(self, cursor: StreamCursor, num_plan_steps: int | None) -> Span:
        """Write a THINK after `<|think_start|>`; returns its contents (truncated: a slot hit its cap)."""
        start = len(cursor.written)
        self.choose(cursor, self.step_choices(num_plan_steps))
        phase_truncated = self.slot(cursor)
        self.choose(cursor, self.gripper_choices)
        next_truncated = self.slot(cursor)
        return Span(cursor.written[start:], truncated=phase_truncated or next_truncated)

    def choose(self, cursor: StreamCursor, choices: list[list[int]]) -> int:
        """Write the greedy choice among token sequences (none a prefix of another); its index."""
        alive = list(range(len(choices)))
        depth = 0
        while True:
            options = sorted({choices[i][depth] for i in alive})
            # One option left: the schema decides it, no forward pass.
            token = options[0] if len(options) == 1 else options[int(cursor.next_logits(options).argmax())]
            cursor.write([token])
            alive = [i for i in alive if choices[i][depth] == token]
            depth += 1
            finished = [i for i in alive if len(choices[i]) == depth]
            if finished:
                return finished[0]

    def slot(self, cursor: StreamCursor) -> bool:
        """Write one free-text slot; whether its cap cut it."""
        for written in range(self.slot_cap):
            logits = cursor.next_logits()
            word_start, in_line, stops = self.masks(logits)
            allowed = word_start if written == 0 else in_line | stops
            token = int(logits.masked_fill(~allowed, float("-inf")).argmax())
            if stops[token]:
                return False
            cursor.write([token])
        return True

    def masks(self, logits: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Masks over the logits' vocabulary: tokens that start a word, that stay on the line, that end a slot."""
        if self._masks is None:
            tokenizer = self.layout.tokenizer
            texts = tokenizer.batch_decode([[i] for i in range(len(tokenizer))])
            control = set(tokenizer.added_tokens_decoder) | set(tokenizer.all_special_ids)
            word_start, in_line, stops = (torch.zeros(logits.shape[-1], dtype=torch.bool) for _ in range(3))
            for token_id, text in enumerate(texts):
                if token_id in control:
                    continue
                if "\n" in text or "\r" in text:
                    stops[token_id] = True
                elif text:
                    in_line[token_id] = True
                    word_start[token_id] = len(text) > 1 and text[0] == " " and not text[1].isspace()
            stops[self.layout.think_end_id] = True
            self._masks = word_start.to(logits.device), in_line.to(logits.device), stops.to(logits.device)
        return self._masks
