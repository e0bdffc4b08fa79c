"""`--env.type=cotinyvla_kitchen`: Gymnasium-Robotics' FrankaKitchen-v1, one sub-task per task id, as a
LeRobot env with the cameras and instruction CoTinyVLA reads.

FrankaKitchen-v1 has no cameras of its own in the observation and no language. Each task id here is
one of its sub-tasks with an instruction (task id 0 opens the microwave, 1 turns on the light
switch, ...); an episode succeeds, and ends, when that sub-task is complete by the env's own test (the
joints within 0.3 of the goal). Observations are LeRobot's `pixels_agent_pos` layout:

- `pixels/image`: the scene from LeRobot's default third-person viewpoint of the env;
- `pixels/image2`: a wrist-like view, from a free camera just behind the fingers looking along the hand's
  approach axis (the model has no camera on the hand);
- `agent_pos`: the 9 joint positions of the arm and fingers, with the env's own observation noise.

Frames are rendered without shadows, reflections or multisampling: on a CPU's software OpenGL that
takes a 128x128 frame from about 1 s to 30 ms. Record and evaluate with this env alike, so a policy
sees the same rendering in both.

Actions are the env's 9 joint velocities in [-1, 1]. The control rate is 12.5 Hz (40 MuJoCo steps of
2 ms); LeRobot's fps fields are integers, so datasets and videos say 12.

LeRobot's `make_env` builds the envs from the config's `sim_settings()`: LeRobot's `envhub` integration
loads `kitchen_sim/env.py`, a folder of this package, which gives one vector env per sub-task of the suite.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from lerobot.envs.configs import EnvConfig

from lerobot_cotinyvla.errors import InputError

ENV_TYPE = "cotinyvla_kitchen"
KITCHEN_SUITE = "franka_kitchen"
KITCHEN_FPS = 12
# FrankaKitchen-v1's own step budget (the `max_episode_steps` of its Gymnasium-Robotics registration).
KITCHEN_EPISODE_LENGTH = 280
STATE_DIM = ACTION_DIM = 9
# The names of the 9 state entries and of the 9 actions, in datasets and in the env LeRobot describes.
KITCHEN_JOINTS = (*(f"joint{i}" for i in range(1, 8)), "finger_right", "finger_left")
KITCHEN_ACTIONS = tuple(f"{joint}_velocity" for joint in KITCHEN_JOINTS)
# The EnvHub folder LeRobot's `envhub` integration builds the envs from: part of this package, not Hub code.
KITCHEN_SIM_DIR = Path(__file__).with_name("kitchen_sim")
# FrankaKitchen-v1's sub-tasks, in task-id order, with the instruction a policy is given.
KITCHEN_TASKS = (
    ("microwave", "open the microwave door"),
    ("light switch", "turn on the light switch"),
    ("slide cabinet", "open the slide cabinet"),
    ("hinge cabinet", "open the left hinge cabinet"),
    ("bottom burner", "turn on the bottom burner"),
    ("top burner", "turn on the top burner"),
    ("kettle", "put the kettle on the top left burner"),
)
THIRD_PERSON_VIEW = {"distance": 2.2, "azimuth": 70.0, "elevation": -35.0, "lookat": (-0.2, 0.5, 2.0)}
# The wrist-like camera sits WRIST_CAMERA_BACKOFF behind the fingertips' site (the fingers then show in the
# lower corners of its view) and looks along the hand's approach axis at a point WRIST_CAMERA_REACH ahead.
WRIST_CAMERA_BACKOFF = 0.12
WRIST_CAMERA_REACH = 0.20
WRIST_CAMERA_TILT = -15.0  # degrees below the approach axis


def kitchen_instructions() -> list[str]:
    return [instruction for _, instruction in KITCHEN_TASKS]


def check_task_id(task_id: int) -> None:
    if not 0 <= task_id < len(KITCHEN_TASKS):
        names = ", ".join(f"{i}: {name}" for i, (name, _) in enumerate(KITCHEN_TASKS))
        raise InputError(f"task_ids: {task_id} is not a Franka Kitchen task id (expected one of {names})")


class KitchenTaskEnv(gym.Env):
    """One FrankaKitchen-v1 sub-task with rendered cameras, `task_description` and `is_success`."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": KITCHEN_FPS}

    def __init__(self, task_id: int, image_size: int = 128):
        check_task_id(task_id)
        self.task_id = task_id
        self.task, self.task_description = KITCHEN_TASKS[task_id]
        self.image_size = image_size
        self.render_mode = "rgb_array"
        # The simulator is built on the first reset: LeRobot's EnvHub loader builds every task's envs once,
        # only to read their factories, each time it builds one task's vector env.
        self._env: Any = None
        self._renderer: mujoco.Renderer | None = None
        self._scene_option = mujoco.MjvOption()
        self._scene_option.sitegroup[:] = 0  # the model's marker sites (axes, targets) are not part of the scene
        image = gym.spaces.Box(0, 255, (image_size, image_size, 3), dtype=np.uint8)
        self.observation_space = gym.spaces.Dict(
            {
                "pixels": gym.spaces.Dict({"image": image, "image2": image}),
                "agent_pos": gym.spaces.Box(-np.inf, np.inf, (STATE_DIM,), dtype=np.float64),
            }
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, (ACTION_DIM,), dtype=np.float32)

    def _camera(self, wrist: bool) -> mujoco.MjvCamera:
        camera = mujoco.MjvCamera()
        camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        if not wrist:
            view = THIRD_PERSON_VIEW
            camera.distance, camera.azimuth, camera.elevation = view["distance"], view["azimuth"], view["elevation"]
            camera.lookat[:] = view["lookat"]
            return camera
        approach = self.data.site_xmat[self._end_effector].reshape(3, 3)[:, 2]
        camera.azimuth = np.degrees(np.arctan2(approach[1], approach[0]))
        camera.elevation = np.degrees(np.arcsin(np.clip(approach[2], -1.0, 1.0))) + WRIST_CAMERA_TILT
        camera.distance = WRIST_CAMERA_BACKOFF + WRIST_CAMERA_REACH
        camera.lookat[:] = self.data.site_xpos[self._end_effector] + WRIST_CAMERA_REACH * approach
        return camera

    def _render(self, wrist: bool) -> np.ndarray:
        if self._renderer is None:
            self.model.vis.quality.offsamples = 0
            self._renderer = mujoco.Renderer(self.model, self.image_size, self.image_size)
        self._renderer.update_scene(self.data, camera=self._camera(wrist), scene_option=self._scene_option)
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        return self._renderer.render().copy()

    def _observation(self, robot_obs: np.ndarray) -> dict:
        return {
            "pixels": {"image": self._render(wrist=False), "image2": self._render(wrist=True)},
            "agent_pos": np.asarray(robot_obs[:STATE_DIM], dtype=np.float64),
        }

    def _build_simulator(self) -> None:
        from gymnasium_robotics.envs.franka_kitchen.kitchen_env import KitchenEnv

        self._env = KitchenEnv(tasks_to_complete=[self.task])
        self.model, self.data = self._env.model, self._env.data
        self._end_effector = self.model.site("end_effector").id

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if self._env is None:
            self._build_simulator()
        obs, _ = self._env.reset(seed=seed)
        return self._observation(obs["observation"]), {"is_success": False, "task": self.task}

    def step(self, action):
        obs, _, completed, _, info = self._env.step(np.asarray(action, dtype=np.float64))
        success = self.task in info["episode_task_completions"]
        info = {"is_success": success, "task": self.task}
        return self._observation(obs["observation"]), float(success), bool(completed), False, info

    def render(self) -> np.ndarray:
        return self._render(wrist=False)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        if self._env is not None:
            self._env.close()


def make_kitchen_env(task_id: int, image_size: int = 128, episode_length: int = KITCHEN_EPISODE_LENGTH) -> gym.Env:
    """A Kitchen sub-task cut after ``episode_length`` control steps by gymnasium's `TimeLimit` (whose
    `_max_episode_steps` is where LeRobot reads its step budget)."""
    env = gym.wrappers.TimeLimit(KitchenTaskEnv(task_id, image_size), max_episode_steps=episode_length)
    # LeRobot reads the instruction from the env it builds; a Gymnasium wrapper does not pass attributes through.
    env.task_description = env.unwrapped.task_description
    return env


@EnvConfig.register_subclass(ENV_TYPE)
@dataclass
class CoTinyVLAKitchenEnv(EnvConfig):
    """Franka Kitchen sub-tasks for lerobot-eval.

    task_ids: sub-tasks by index into KITCHEN_TASKS (None: all seven; the scripted expert covers 0 and 1).
    episode_length: control steps before a failed episode is cut (default: the env's own, KITCHEN_EPISODE_LENGTH).
    observation_height / observation_width: rendered frame size; record and evaluate at the same one.
    """

    task: str = KITCHEN_SUITE
    task_ids: list[int] | None = None
    fps: int = KITCHEN_FPS
    episode_length: int = KITCHEN_EPISODE_LENGTH
    observation_height: int = 128
    observation_width: int = 128

    def __post_init__(self):
        if self.task != KITCHEN_SUITE:
            raise InputError(f"task: {ENV_TYPE} has one suite, {KITCHEN_SUITE!r}; got {self.task!r}")
        if self.observation_height != self.observation_width:
            raise InputError(
                f"observation_height/observation_width: square frames expected, got "
                f"{self.observation_height}x{self.observation_width}"
            )
        if self.task_ids is not None and not self.task_ids:
            raise InputError("task_ids: expected at least one Franka Kitchen task id, or none given for all seven")
        for task_id in self.task_ids or []:
            check_task_id(task_id)
        if self.episode_length < 1:
            raise InputError(f"episode_length: expected at least 1 control step, got {self.episode_length}")

    def sim_settings(self) -> dict[str, Any]:
        """LeRobot's `envhub` integration on `kitchen_sim/`, the folder's `env.py` being this package's own code
        (hence `trust_remote_code`); the folder's `sim_settings` names the state, the actions and the robot."""
        return {
            "type": "envhub",
            "task": self.task,
            "fps": self.fps,
            "kwargs": {
                "hub_path": str(KITCHEN_SIM_DIR),
                "trust_remote_code": True,
                "make_env_kwargs": {
                    "task_ids": self.task_ids,
                    "image_size": self.observation_height,
                    "episode_length": self.episode_length,
                },
            },
        }
