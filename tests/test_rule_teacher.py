import numpy as np
import pytest

from lerobot_cotinyvla.data.rule_teacher import grasp_cycles, plan_for, plan_units, think_labels
from lerobot_cotinyvla.reasoning import parse_plan, parse_think
from lerobot_cotinyvla.robot_profiles import LIBERO_PANDA


def states_with_gap(gaps: list[float]) -> np.ndarray:
    states = np.zeros((len(gaps), 8), dtype=np.float32)
    states[:, 6], states[:, 7] = np.array(gaps) / 2, -np.array(gaps) / 2
    return states


def test_pick_and_place_plan_names_object_and_target():
    plan = plan_for("pick up the black bowl next to the ramekin and place it on the plate")
    assert plan == [
        "reach the black bowl next to the ramekin",
        "grasp the black bowl next to the ramekin",
        "lift the black bowl",
        "move above the plate",
        "lower the black bowl onto the plate",
        "release the black bowl",
    ]


@pytest.mark.parametrize(
    ("instruction", "units"),
    [
        ("put both the alphabet soup and the tomato sauce in the basket", 2),
        ("put both moka pots on the stove", 2),
        ("open the top drawer and put the bowl inside", 2),
        ("turn on the stove and put the moka pot on it", 2),
        ("put the yellow and white mug in the microwave and close it", 2),
        ("push the plate to the front of the stove", 1),
    ],
)
def test_compound_instructions_become_one_unit_per_manipulation(instruction, units):
    assert len(plan_units(instruction)) == units


def test_pronouns_resolve_to_the_previous_target():
    assert "lower the moka pot onto the stove" in plan_for("turn on the stove and put the moka pot on it")
    assert "push the microwave closed" in plan_for("put the yellow and white mug in the microwave and close it")


def test_unreadable_instruction_is_named():
    with pytest.raises(ValueError, match="cannot read the clause 'wave at the camera'"):
        plan_for("wave at the camera")


def test_grasp_cycles_follow_the_finger_gap():
    gaps = [0.08] * 5 + [0.02] * 10 + [0.08] * 5 + [0.01] * 3
    assert grasp_cycles(states_with_gap(gaps), LIBERO_PANDA) == [(5, 15), (20, 23)]


def test_think_phases_follow_the_gripper_events():
    gaps = [0.08] * 40 + [0.02] * 40 + [0.08] * 40
    plan, labels = think_labels(
        "pick up the milk and place it in the basket", states_with_gap(gaps), LIBERO_PANDA, 20, 8
    )
    steps = [
        parse_think(text, len(parse_plan("\n".join(f"{i}. {p}" for i, p in enumerate(plan, 1))))) for _, text in labels
    ]
    assert len(labels) == 10
    assert [t.step for t in steps] == sorted(t.step for t in steps)  # phases never go back
    assert steps[0].step == 1 and steps[0].gripper == "OPEN"
    assert steps[-1].step == 6 and steps[-1].gripper == "OPEN"
    assert any(t.gripper == "CLOSED" and t.step in (3, 4, 5) for t in steps)


def test_every_chunk_labels_each_chunk_start_with_the_phase_of_that_frame():
    """The rule teacher's THINK at every chunk (what the quickstart writes): one per chunk start, each
    with the step of its own frame, where 10 per episode leave chunks to reuse an earlier THINK."""
    gaps = [0.08] * 40 + [0.02] * 40 + [0.08] * 40  # 120 frames: 15 chunks of 8
    instruction = "pick up the milk and place it in the basket"
    _, sparse = think_labels(instruction, states_with_gap(gaps), LIBERO_PANDA, 20, 8)
    plan, dense = think_labels(instruction, states_with_gap(gaps), LIBERO_PANDA, 20, 8, every_chunk=True)
    assert [round(t * 20) for t, _ in dense] == list(range(0, 120, 8))
    assert len(sparse) == 10 and set(sparse) < set(dense)
    steps = [parse_think(text, len(plan)).step for _, text in dense]
    assert steps[4] == 2 and steps[5] == 3  # frame 32 before the closing at 40 (grasp), frame 40 holding (lift)
