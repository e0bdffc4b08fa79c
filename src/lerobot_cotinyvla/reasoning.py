"""The reasoning schema: the PLAN and THINK spans, how they are written, parsed and checked.

PLAN is an ordered list of subgoals, one per line (``1. pick up the bowl``). THINK has exactly three
slots (paper, Sec. 3.2)::

    Phase: step k: <short description>
    Gripper: OPEN|CLOSED|PARTIALLY_CLOSED
    Next: <short action description>

``k`` indexes the PLAN (1-based), so a THINK can only be validated against the PLAN of its episode.
"""

from __future__ import annotations

import enum
import re
from dataclasses import dataclass

# Control tokens added to the backbone vocabulary. Qwen3.5 already owns `<think>`/`</think>` and its
# chat template emits an empty think block, so we use `<|...|>` names that no Qwen3.5 tokenizer or
# template produces; they can therefore never be confused with the backbone's own reasoning markup.
PLAN_START = "<|plan_start|>"
PLAN_END = "<|plan_end|>"
THINK_START = "<|think_start|>"
THINK_END = "<|think_end|>"
PROPRIO_TOKEN = "<|proprio|>"
ACTION_QUERY_TOKEN = "<|action_query|>"
REASONING_SPECIAL_TOKENS = (PLAN_START, PLAN_END, THINK_START, THINK_END, PROPRIO_TOKEN, ACTION_QUERY_TOKEN)


class GripperState(enum.StrEnum):
    OPEN = "OPEN"
    CLOSED = "CLOSED"
    PARTIALLY_CLOSED = "PARTIALLY_CLOSED"


def panda_finger_gap(finger_joints) -> float:
    """Gap between the fingers of LIBERO's Panda gripper, whose two finger joints sit at +gap/2 and -gap/2."""
    return float(finger_joints[0]) - float(finger_joints[1])


class ReasoningFormatError(ValueError):
    """A PLAN or THINK span does not follow the schema."""


@dataclass(frozen=True)
class Think:
    step: int
    phase: str
    gripper: GripperState
    next_action: str

    def format(self) -> str:
        return f"Phase: step {self.step}: {self.phase}\nGripper: {self.gripper}\nNext: {self.next_action}"


_THINK_RE = re.compile(
    r"^Phase: step (?P<step>\d+): (?P<phase>[^\n]+)\nGripper: (?P<gripper>[A-Z_]+)\nNext: (?P<next>[^\n]+)$"
)
_PLAN_LINE_RE = re.compile(r"^(?P<index>\d+)\. (?P<subgoal>\S[^\n]*)$")


def format_plan(subgoals: list[str]) -> str:
    if not subgoals:
        raise ReasoningFormatError("a PLAN needs at least one subgoal")
    for subgoal in subgoals:
        if not subgoal.strip() or "\n" in subgoal:
            raise ReasoningFormatError(f"PLAN subgoal must be one non-empty line, got {subgoal!r}")
    return "\n".join(f"{i}. {subgoal.strip()}" for i, subgoal in enumerate(subgoals, start=1))


def parse_plan(text: str) -> list[str]:
    """Subgoals of a PLAN span; raises ReasoningFormatError when lines are not numbered 1..n."""
    lines = text.strip().split("\n")
    subgoals = []
    for expected_index, line in enumerate(lines, start=1):
        match = _PLAN_LINE_RE.match(line.strip())
        if match is None or int(match["index"]) != expected_index:
            raise ReasoningFormatError(f"PLAN line {expected_index} should read '{expected_index}. ...', got {line!r}")
        subgoals.append(match["subgoal"].strip())
    return subgoals


def parse_think(text: str, num_plan_steps: int | None = None) -> Think:
    """Parse a THINK span; with ``num_plan_steps`` also check that the phase indexes the PLAN."""
    match = _THINK_RE.match(text.strip())
    if match is None:
        raise ReasoningFormatError(
            f"THINK must read 'Phase: step k: ...\\nGripper: OPEN|CLOSED|PARTIALLY_CLOSED\\nNext: ...', got {text!r}"
        )
    try:
        gripper = GripperState(match["gripper"])
    except ValueError as e:
        raise ReasoningFormatError(
            f"THINK Gripper must be one of {[g.value for g in GripperState]}, got {match['gripper']!r}"
        ) from e
    step = int(match["step"])
    if step < 1 or (num_plan_steps is not None and step > num_plan_steps):
        raise ReasoningFormatError(f"THINK Phase step {step} is outside the PLAN's steps 1..{num_plan_steps}")
    return Think(step=step, phase=match["phase"].strip(), gripper=gripper, next_action=match["next"].strip())
