"""The scripted expert solves the LIBERO tasks it claims, in the real simulator."""

import os

import numpy as np
import pytest

from lerobot_cotinyvla.data.demos import privileged_state
from lerobot_cotinyvla.data.scripted_expert import PickPlaceExpert, yaw_error
from lerobot_cotinyvla.envs.libero import make_task_env

needs_libero = pytest.mark.skipif(
    "COTINYVLA_LIBERO_ASSETS" not in os.environ, reason="needs the offline LIBERO assets (../shared/libero-assets)"
)


def run_expert(suite: str, task_id: int, max_steps: int = 300, layout: int = 0) -> tuple[bool, int]:
    """Run the expert like `cotinyvla demos`; LeRobot's env takes the next initial layout at each reset."""
    env, _ = make_task_env(suite, task_id, image_size=32)
    try:
        for seed in range(layout + 1):
            env.reset(seed=seed)
        simulator = env._env.env
        expert = PickPlaceExpert.for_env(simulator)
        for step in range(1, max_steps + 1):
            _, _, _, _, info = env.step(expert.act(privileged_state(simulator, expert.target_name)))
            if info.get("is_success"):
                return True, step
        return False, max_steps
    finally:
        env.close()


@pytest.mark.parametrize("closing_angle", [0.8, 0.8 + np.pi, 0.8 - np.pi])
def test_yaw_error_turns_the_finger_axis_either_way_round(closing_angle):
    """A top-down gripper turned by yaw 0.3 closes its fingers along the line at 0.3 + pi/2."""
    top_down_turned = np.array([np.cos(0.15), np.sin(0.15), 0.0, 0.0])  # xyzw of Rz(0.3) Rx(pi)
    assert yaw_error(top_down_turned, closing_angle) == pytest.approx(0.8 - 0.3 - np.pi / 2)


@needs_libero
@pytest.mark.parametrize(("suite", "task_id"), [("libero_spatial", 0), ("libero_object", 0)])
def test_expert_solves_a_pick_and_place_task(suite, task_id):
    success, steps = run_expert(suite, task_id)
    assert success, f"{suite}/{task_id} not solved in {steps} steps"


@needs_libero
@pytest.mark.slow
@pytest.mark.parametrize("task_id", [1, 2, 3, 4, 5, 7, 8, 9])
def test_expert_solves_the_other_spatial_tasks(task_id):
    assert run_expert("libero_spatial", task_id)[0]


@needs_libero
@pytest.mark.slow
@pytest.mark.parametrize("layout", [0, 1])
@pytest.mark.parametrize("task_id", [2, 9])
def test_expert_solves_the_wine_bottle_goal_tasks(task_id, layout):
    """The bottle is gripped by the neck: lowered to its middle, the hand lands on the neck and topples it."""
    success, steps = run_expert("libero_goal", task_id, layout=layout)
    assert success, f"libero_goal/{task_id} layout {layout} not solved in {steps} steps"
