"""The decoding caps hold every rule-teacher PLAN, THINK and slot of LIBERO's 40 instructions.

A PLAN cut by its cap no longer parses, and the Phase choices then fall back to steps 1..9. Counted
with the tiny tokenizer: its small BPE vocabulary splits words at least as finely as Qwen3.5's.
"""

import pytest
from transformers import AutoTokenizer

from lerobot_cotinyvla.data.paraphrase import libero_instructions
from lerobot_cotinyvla.data.rule_teacher import plan_for
from lerobot_cotinyvla.policy.configuration_cotinyvla import CoTinyVLAConfig
from lerobot_cotinyvla.reasoning import GripperState, Think, format_plan

DEFAULTS = CoTinyVLAConfig()


@pytest.fixture(scope="module")
def plans() -> dict[str, list[str]]:
    return {instruction: plan_for(instruction) for instruction in libero_instructions()}


def test_the_longest_plan_fits_max_plan_tokens(tiny_backbone, plans):
    tokenizer = AutoTokenizer.from_pretrained(tiny_backbone)
    lengths = {instruction: len(tokenizer(format_plan(plan)).input_ids) for instruction, plan in plans.items()}
    assert len(lengths) == 40
    assert max(len(plan) for plan in plans.values()) == 12  # libero_10's two-object tasks
    assert max(lengths.values()) < DEFAULTS.max_plan_tokens, max(lengths.items(), key=lambda item: item[1])


def test_the_longest_think_and_slot_fit_their_caps(tiny_backbone, plans):
    tokenizer = AutoTokenizer.from_pretrained(tiny_backbone)
    for plan in plans.values():
        for step, goal in enumerate(plan, start=1):
            think = Think(step, goal, GripperState.PARTIALLY_CLOSED, plan[-1]).format()
            assert len(tokenizer(think).input_ids) < DEFAULTS.max_think_tokens
            assert len(tokenizer(" " + goal).input_ids) < DEFAULTS.max_think_slot_tokens, goal
