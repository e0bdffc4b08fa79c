"""The paper's reasoning-consistency figures, from the per-episode records of an evaluation run.

- Gripper agreement: the THINK's Gripper slot against the state measured from the fingers' gap at the
  chunk's step (`robot_profiles.LIBERO_PANDA`, the thresholds the teacher's labels use), per
  measured state, over the chunks whose THINK parses.
- Phase regressions: the Phase step index moving backwards from one parsed chunk to the next within
  an episode, over all such transitions (the paper: 51 of 1,552 chunks; 0.8% on Spatial).
- Malformed and truncated spans, over all chunks (the paper: none of 1,552).
- PLAN length: subgoals of the episodes' PLANs that parse, and how many PLANs do not.
"""

from __future__ import annotations

import statistics
from dataclasses import dataclass

from lerobot_cotinyvla.reasoning import GripperState


@dataclass(frozen=True)
class GripperAgreement:
    measured: str
    chunks: int
    agreeing: int

    @property
    def rate(self) -> float:
        return self.agreeing / self.chunks


@dataclass(frozen=True)
class ReasoningConsistency:
    run: str
    suite: str
    episodes: int
    chunks: int
    malformed: int
    truncated: int
    parsed: int
    gripper: list[GripperAgreement]
    phase_transitions: int
    phase_regressions: int
    plans: int
    unparsed_plans: int
    plan_steps_median: float | None

    @property
    def regression_rate(self) -> float | None:
        return self.phase_regressions / self.phase_transitions if self.phase_transitions else None


def reasoning_consistency(run: str, suite: str, records: list[dict]) -> ReasoningConsistency | None:
    """The figures over ``records`` (one suite's episodes); None when no episode has a chunk (another policy)."""
    chunks = [chunk for record in records for chunk in record["chunks"]]
    if not chunks:
        return None
    parsed = [chunk for chunk in chunks if chunk["think_parsed"] is not None]
    gripper = []
    for state in GripperState:
        measured = [chunk for chunk in parsed if chunk["gripper_measured"] == state.value]
        if measured:
            agreeing = sum(chunk["think_parsed"]["gripper"] == state.value for chunk in measured)
            gripper.append(GripperAgreement(state.value, len(measured), agreeing))
    transitions = regressions = 0
    for record in records:
        steps = [chunk["think_parsed"]["phase_step"] for chunk in record["chunks"] if chunk["think_parsed"]]
        transitions += max(0, len(steps) - 1)
        regressions += sum(later < earlier for earlier, later in zip(steps, steps[1:], strict=False))
    plans = [record for record in records if record["plan"] is not None]
    plan_steps = [record["plan_steps"] for record in plans if record["plan_steps"] is not None]
    return ReasoningConsistency(
        run=run,
        suite=suite,
        episodes=len(records),
        chunks=len(chunks),
        malformed=sum(chunk["malformed"] for chunk in chunks),
        truncated=sum(chunk["truncated"] for chunk in chunks),
        parsed=len(parsed),
        gripper=gripper,
        phase_transitions=transitions,
        phase_regressions=regressions,
        plans=len(plans),
        unparsed_plans=len(plans) - len(plan_steps),
        plan_steps_median=statistics.median(plan_steps) if plan_steps else None,
    )
