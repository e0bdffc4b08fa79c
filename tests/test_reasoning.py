import pytest

from lerobot_cotinyvla.reasoning import (
    GripperState,
    ReasoningFormatError,
    Think,
    format_plan,
    parse_plan,
    parse_think,
)
from lerobot_cotinyvla.robot_profiles import LIBERO_PANDA


def test_think_round_trips_through_its_text():
    think = Think(3, "lift the black bowl", GripperState.PARTIALLY_CLOSED, "move above the plate")
    assert parse_think(think.format(), num_plan_steps=6) == think


def test_plan_round_trips_through_its_text():
    subgoals = ["reach the bowl", "grasp the bowl", "place it"]
    assert format_plan(subgoals) == "1. reach the bowl\n2. grasp the bowl\n3. place it"
    assert parse_plan(format_plan(subgoals)) == subgoals


def test_gripper_outside_the_vocabulary_is_rejected():
    with pytest.raises(ReasoningFormatError, match="Gripper must be one of"):
        parse_think("Phase: step 1: reach\nGripper: HALF_OPEN\nNext: grasp")


def test_phase_step_must_index_the_plan():
    with pytest.raises(ReasoningFormatError, match="outside the PLAN's steps 1..2"):
        parse_think("Phase: step 3: reach\nGripper: OPEN\nNext: grasp", num_plan_steps=2)


def test_plan_lines_must_be_numbered_in_order():
    with pytest.raises(ReasoningFormatError, match="PLAN line 2"):
        parse_plan("1. reach\n3. grasp")


@pytest.mark.parametrize(
    ("gap", "state"),
    [(0.08, GripperState.OPEN), (0.05, GripperState.PARTIALLY_CLOSED), (0.01, GripperState.CLOSED)],
)
def test_gripper_hint_thresholds(gap, state):
    assert LIBERO_PANDA.gripper_state_of_opening(gap) is state
