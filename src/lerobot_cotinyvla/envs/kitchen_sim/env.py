"""`--env.type=cotinyvla_kitchen` as LeRobot's `envhub` integration reads an env: `make_env` and `sim_settings`.

`CoTinyVLAKitchenEnv.sim_settings()` (`envs/kitchen.py`) points the integration at this folder, installed with
the plugin, so its `trust_remote_code=True` runs this file and no code from the Hub. LeRobot's `gym` integration
would give the suite one task id; the integration here takes the suite's task ids from `make_env`.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import gymnasium as gym

from lerobot_cotinyvla.envs.kitchen import (
    KITCHEN_ACTIONS,
    KITCHEN_EPISODE_LENGTH,
    KITCHEN_FPS,
    KITCHEN_JOINTS,
    KITCHEN_SUITE,
    KITCHEN_TASKS,
    make_kitchen_env,
)
from lerobot_cotinyvla.robot_profiles import FRANKA_KITCHEN


def make_env(
    n_envs: int,
    use_async_envs: bool = False,
    task_ids: list[int] | None = None,
    image_size: int = 128,
    episode_length: int = KITCHEN_EPISODE_LENGTH,
) -> dict[str, dict[int, gym.vector.SyncVectorEnv]]:
    """`{franka_kitchen: {task_id: vector env}}`, all seven sub-tasks when ``task_ids`` is None.

    LeRobot takes each vector env's factories and builds and steps the envs itself (in worker processes
    for ``use_async_envs``), so the vector env is always a `SyncVectorEnv`; the factories are
    `make_kitchen_env` partials, which a worker process can unpickle.
    """
    del use_async_envs  # LeRobot's `LocalVectorEnv` decides where the envs run.
    task_ids = list(range(len(KITCHEN_TASKS))) if task_ids is None else task_ids
    return {
        KITCHEN_SUITE: {
            task_id: gym.vector.SyncVectorEnv([partial(make_kitchen_env, task_id, image_size, episode_length)] * n_envs)
            for task_id in task_ids
        }
    }


def sim_settings(task: str, **make_env_kwargs: Any) -> dict[str, Any]:
    """The suite's control rate, control mode (joint velocities: a change of the joint positions per step),
    state and action names and robot, the same for every ``task`` and option."""
    return {
        "fps": KITCHEN_FPS,
        "control_mode": "delta",
        "semantics": "cotinyvla_kitchen-joint-velocity-v1",
        "state_names": list(KITCHEN_JOINTS),
        "action_names": list(KITCHEN_ACTIONS),
        "robot_type": FRANKA_KITCHEN.robot_type,
    }
