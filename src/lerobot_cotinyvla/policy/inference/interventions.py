"""The paper's test-time interventions, applied by the inference engine.

Selected with `--policy.test_time_intervention=NAME` (and `--policy.intervention_text=...` where the
intervention takes a text) on the lerobot-eval command line; "none" runs the policy as trained.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np
import torch

from lerobot_cotinyvla.data.paraphrase import paraphrases_for
from lerobot_cotinyvla.envs.held_out_language import rewrite_instruction
from lerobot_cotinyvla.errors import InputError

INTERVENTIONS = {
    "none": "the policy as trained",
    "empty_plan": "the PLAN span is left empty",
    "given_plan": "the PLAN span holds intervention_text (e.g. a contradictory plan) instead of a generated one",
    "no_reasoning": "no PLAN and no THINK span: the action query follows the frames and proprio",
    "repeat_last_frame": "every history slot shows the most recent frame",
    "reverse_history": "the frame history in reverse order (newest first)",
    "occlude_third": "black third-person frames",
    "occlude_wrist": "black wrist frames",
    "paraphrase": "instruction replaced by intervention_text, or by the first controlled paraphrase",
    "held_out_paraphrase": "instruction replaced by a rewrite no training paraphrase contains (a held-out verb)",
    "politeness": "instruction prefixed by a politeness marker (intervention_text, default 'please')",
}
DEFAULT_POLITENESS_MARKER = "please"

Frame = tuple[torch.Tensor, torch.Tensor]  # (patches (V, P, D), grid (V, 3)) of one environment step


def stack_frames(frames: list[Frame]) -> tuple[torch.Tensor, torch.Tensor]:
    """The backbone's image inputs for frames in stream order: patches (N, D) and grids (images, 3)."""
    return torch.cat([patches.flatten(0, 1) for patches, _ in frames]), torch.cat([grid for _, grid in frames])


@dataclass(frozen=True)
class Intervention:
    """``seed``: the seed of the instruction interventions' draws (`CoTinyVLAConfig.intervention_seed`)."""

    name: str = "none"
    text: str | None = None
    seed: int = 42

    def __post_init__(self) -> None:
        if self.name not in INTERVENTIONS:
            choices = "\n".join(f"  {name}: {what}" for name, what in INTERVENTIONS.items())
            raise InputError(f"test_time_intervention: unknown {self.name!r}; expected one of\n{choices}")
        if self.name == "given_plan" and not self.text:
            raise InputError("test_time_intervention=given_plan needs the PLAN text in --policy.intervention_text")

    @property
    def removes_reasoning(self) -> bool:
        return self.name == "no_reasoning"

    @property
    def plan_text(self) -> str | None:
        """The PLAN used instead of a generated one, or None to generate it."""
        return {"empty_plan": "", "given_plan": self.text}.get(self.name)

    @property
    def streams_frames(self) -> bool:
        """Whether each history slot is known when its frame arrives (not so when the newest fills them)."""
        return self.name not in ("repeat_last_frame", "reverse_history")

    @property
    def occluded_view(self) -> str | None:
        return {"occlude_third": "third", "occlude_wrist": "wrist"}.get(self.name)

    def instruction(self, instruction: str) -> str:
        if self.name == "politeness":
            return f"{self.text or DEFAULT_POLITENESS_MARKER} {instruction}"
        if self.name == "held_out_paraphrase":
            return self.held_out_rewrite(instruction)
        if self.name != "paraphrase":
            return instruction
        if self.text:
            return self.text
        try:
            return paraphrases_for(instruction, self.seed)[0]
        except (RuntimeError, ValueError) as e:
            raise InputError(
                f"test_time_intervention=paraphrase: the controlled lexicon has no paraphrase of {instruction!r}; "
                "give one with --policy.intervention_text"
            ) from e

    def held_out_rewrite(self, instruction: str) -> str:
        """Level 1 of the offline suite's language axis: the leading verb swapped for one no training
        paraphrase uses, drawn from the seed and the instruction (the same rewrite in every episode)."""
        try:
            return rewrite_instruction(
                instruction, 1, np.random.default_rng([self.seed, zlib.crc32(instruction.encode())])
            )
        except KeyError as e:
            raise InputError(
                f"test_time_intervention=held_out_paraphrase: no held-out verb for the instruction {instruction!r} "
                "(envs/held_out_language.py covers LIBERO's leading verbs)"
            ) from e

    def history(self, frames: list[Frame]) -> list[Frame]:
        """The frame history (oldest first) as the intervention shows it."""
        if self.name == "repeat_last_frame":
            return [frames[-1]] * len(frames)
        if self.name == "reverse_history":
            return frames[::-1]
        return frames
