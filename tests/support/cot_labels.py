"""The tests' one PLAN and its THINKs: the CoT labels of their datasets and batches."""

from __future__ import annotations

from lerobot_cotinyvla.data.cot_columns import episode_rows
from lerobot_cotinyvla.reasoning import GripperState, Think

PLAN = ["reach the bowl", "grasp the bowl", "move above the target", "release the bowl"]


def think_text(step: int = 2, gripper: GripperState = GripperState.CLOSED) -> str:
    """The THINK of PLAN step ``step`` (1-based), naming the step after it as the next one."""
    return Think(step, PLAN[step - 1], gripper, PLAN[min(step, len(PLAN) - 1)]).format()


def cot_rows(think: str | None = None, paraphrases=("could you pick up the bowl?",)) -> list[dict]:
    """One episode's `language_persistent` rows: the PLAN, one THINK at 0 s and the paraphrases."""
    return episode_rows(PLAN, [(0.0, think or think_text())], list(paraphrases))
