"""`--env.type=cotinyvla_libero`: LeRobot's LIBERO env under the paper's protocol, with episode records.

The paper's protocol: episode k of a task starts from the task's init state k, with a seed derived
from the evaluation seed, the suite and the task. lerobot-eval resets every sub-env of a batch of n
once per rollout and never autoresets one, so sub-env j's r-th episode is episode k = r * n + j, and
it starts from init state k (LeRobot's `libero` type too). LeRobot's seeds are `seed + k` for every
task alike. Here:

- the seed of episode k is drawn from (seed, suite, task, k) by NumPy's `SeedSequence`, where
  lerobot-eval passes seed + k;
- an episode that fails ends at the step budget with `truncated` in the sub-env's own step, which
  writes the episode's record then;
- with `init_states_from`, a task starts from another task's init states and scenes (its init state k and
  the seed of its episode k): in a suite whose tasks share one scene (libero_goal), the instruction and
  the goal predicate are then the only difference between two tasks' episodes, so the same starting
  state told two things must do two things;
- with `first_episode`, a run's episode k is the protocol's episode `first_episode` + k (its init state and
  seed): a 50-trial run can be split across machines, or started past the init states a recording used;
- with `records_dir`, every finished episode appends a record (`eval/episode_records.py`) and, as
  `think_videos` selects, a video with the policy's PLAN and THINK under both views.

LeRobot builds the envs from `sim_settings()`, as it builds every env: its `envhub` integration loads
`libero_sim/env.py`, a folder of this package, whose `make_env` gives the sub-envs here per task group
and task. They hand on LeRobot's `libero` observation (`envs.libero.lerobot_observation`: frames
upright, the 8-dim state), and the env is described with the `libero` integration's settings, so the
policy, the processors and lerobot-eval see what the `libero` type gives them.
"""

from __future__ import annotations

import json
import uuid
from dataclasses import dataclass, fields
from functools import cache, lru_cache, partial
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from lerobot.envs.configs import EnvConfig, LiberoEnvConfig
from lerobot.utils.constants import OBS_IMAGES, OBS_STATE

from lerobot_cotinyvla.envs.libero import episode_seed, lerobot_observation, libero_suite, libero_task_env_class
from lerobot_cotinyvla.errors import InputError
from lerobot_cotinyvla.eval.episode_records import EpisodeOutcome, EpisodeRecorder
from lerobot_cotinyvla.eval.think_video import ThinkVideoSelection
from lerobot_cotinyvla.reasoning import panda_finger_gap

ENV_TYPE = "cotinyvla_libero"
# The EnvHub folder LeRobot's `envhub` integration builds the envs from: part of this package, not Hub code.
LIBERO_SIM_DIR = Path(__file__).with_name("libero_sim")
# Fields that do not shape the sub-envs and are no plain values: LeRobot reads them from the config itself.
POLICY_SIDE_FIELDS = ("features", "features_map", "server")


@EnvConfig.register_subclass(ENV_TYPE)
@dataclass
class CoTinyVLALiberoEnv(LiberoEnvConfig):
    """LeRobot's `libero` config plus the protocol above.

    records_dir: write `episodes.jsonl` (and `videos/`) here; a folder that already holds records
        is refused. Needs `--eval.use_async_envs=false` when `--eval.batch_size` is above one, and
        `max_parallel_tasks=1` (one policy serves the tasks' episodes one task at a time).
    think_videos: which recorded episodes get a reasoning video: "none", "all", "failures" or
        "first:N" (episodes 0..N-1 of every task).
    fast_render: render without multisampling and reflections (`envs.libero.render_fast`), faster
        env steps on a CPU (benchmarks/results/libero_render_cpu.md); for policies whose demonstrations were
        recorded so (`cotinyvla quickstart`).
    init_states_from: with `task_ids`, task ``task_ids[i]`` starts from the init states and scenes of task
        ``init_states_from[i]`` of the same suite (its instruction and goal predicate stay its own). The
        tasks must share one scene (the same init-state layout), as libero_goal's do.
    first_episode: the run's episode k of each task is the protocol's episode ``first_episode + k``: the same
        init state and seed as in a run from episode 0, so the parts of a split run together are that run,
        and an evaluation can start at the first init state a recording never used.
    """

    records_dir: str | None = None
    think_videos: str = "first:1"
    fast_render: bool = False
    init_states_from: list[int] | None = None
    first_episode: int = 0

    def __post_init__(self):
        super().__post_init__()
        ThinkVideoSelection(self.think_videos)
        if self.is_libero_plus:
            raise InputError(f"is_libero_plus: {ENV_TYPE} runs stock LIBERO; use --env.type=libero_plus")
        if self.records_dir is not None and self.max_parallel_tasks != 1:
            raise InputError(
                f"max_parallel_tasks: records join one policy's chunks to one task's episodes at a time; "
                f"expected 1 with records_dir, got {self.max_parallel_tasks}"
            )
        if self.first_episode < 0:
            raise InputError(f"first_episode: expected an episode index of 0 or more, got {self.first_episode}")
        if self.init_states_from is not None:
            if self.task_ids is None or len(self.init_states_from) != len(self.task_ids):
                raise InputError(
                    f"init_states_from: expected one task per entry of task_ids ({self.task_ids}); "
                    f"got {self.init_states_from}"
                )
            if len(set(self.task_ids)) != len(self.task_ids):
                raise InputError(f"task_ids: each task once with init_states_from; got {self.task_ids}")
        # One evaluation's envs share one recorder; a second evaluation with this records_dir is refused.
        self.run_id = uuid.uuid4().hex

    def sim_settings(self) -> dict[str, Any]:
        """LeRobot's `envhub` integration on `libero_sim/`, whose `env.py` is this package's own code (hence
        `trust_remote_code`); it rebuilds this config from its fields to give the sub-envs and the settings."""
        env_fields = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in POLICY_SIDE_FIELDS}
        return {
            "type": "envhub",
            "task": self.task,
            "kwargs": {
                "hub_path": str(LIBERO_SIM_DIR),
                "trust_remote_code": True,
                "make_env_kwargs": {"env_type": self.type, "fields": env_fields, "run_id": self.run_id},
            },
        }

    def libero_sim_settings(self) -> dict[str, Any]:
        """The settings LeRobot's `libero` integration declares for this config (control rate and mode, state and
        action names, robot) and the name of its observation and action conventions."""
        from lerobot.sim import SimConfig
        from lerobot.sim.integrations import libero

        settings = libero.sim_settings(self.task, **super().sim_settings()["kwargs"])
        return {**settings, "semantics": SimConfig(type="libero", task=self.task, **settings).semantics}

    def task_groups(self) -> list[tuple[str, str, dict]]:
        """lerobot-eval's task groups (each suite of ``task`` here): (group, suite, what its sub-envs are given)."""
        return [(suite, suite, {}) for suite in comma_list(self.task)]

    def vector_envs(self, n_envs: int) -> dict[str, dict[int, gym.vector.SyncVectorEnv]]:
        """Per task group and task, a vector env of the ``n_envs`` sub-envs of a batch: what `libero_sim/env.py`
        gives LeRobot, which builds the sub-envs again from the vector env's factories, in worker processes
        with `--eval.use_async_envs=true` (its `LocalVectorEnv`)."""
        suites = {suite_name: libero_suite(suite_name) for _, suite_name, _ in self.task_groups()}
        task_ids = {name: self.suite_task_ids(name, suite.n_tasks) for name, suite in suites.items()}
        recorder = (
            EpisodeRecorder(self.records_dir, ThinkVideoSelection(self.think_videos), self.fps)
            if self.records_dir is not None
            else None
        )
        init_states_from = dict(zip(self.task_ids, self.init_states_from, strict=True)) if self.init_states_from else {}
        envs: dict[str, dict[int, gym.vector.SyncVectorEnv]] = {}
        for group, suite_name, group_kwargs in self.task_groups():
            envs[group] = {}
            for task_id in task_ids[suite_name]:
                make = partial(
                    self.make_sub_env,
                    suites[suite_name],
                    suite_name,
                    task_id,
                    n_envs=n_envs,
                    recorder=recorder,
                    group=group,
                    group_kwargs={**group_kwargs, "init_state_task_id": init_states_from.get(task_id)},
                )
                envs[group][task_id] = gym.vector.SyncVectorEnv([partial(make, slot=slot) for slot in range(n_envs)])
        return envs

    def suite_task_ids(self, suite_name: str, n_tasks: int) -> list[int]:
        """The suite's tasks `task_ids` names (None: all); the ids in `task_ids` and `init_states_from` checked."""
        if self.task_ids is None:
            return list(range(n_tasks))
        for field, requested in (("task_ids", self.task_ids), ("init_states_from", self.init_states_from)):
            if requested is not None and not (requested and all(0 <= task_id < n_tasks for task_id in requested)):
                raise InputError(f"{field}: {suite_name} has tasks 0-{n_tasks - 1}; got {requested}")
        return sorted(set(self.task_ids))

    def sub_env_class(self) -> type[gym.Env]:
        return protocol_env_class()

    def make_sub_env(
        self, suite, suite_name: str, task_id: int, slot: int, n_envs: int, recorder, group: str, group_kwargs: dict
    ) -> gym.Env:
        """Sub-env ``slot`` of a batch, with the arguments LeRobot's `libero` integration gives its own."""
        kwargs = dict(self.gym_kwargs)
        kwargs.pop("task_ids", None)
        return self.sub_env_class()(
            task_suite=suite,
            task_id=task_id,
            task_suite_name=suite_name,
            camera_name=self.camera_name,
            init_states=self.init_states,
            episode_length=self.episode_length,
            episode_index=slot,
            n_envs=n_envs,
            control_mode=self.control_mode,
            camera_name_mapping=self.camera_name_mapping,
            recorder=recorder,
            task_group=group,
            fast_render=self.fast_render,
            first_episode=self.first_episode,
            **group_kwargs,
            **kwargs,
        )


def comma_list(text: str) -> list[str]:
    return [entry.strip() for entry in text.split(",") if entry.strip()]


def plugin_config(env_type: str, env_fields: dict) -> CoTinyVLALiberoEnv:
    """The config `sim_settings()` was called on, rebuilt from its fields (checked again)."""
    config_class = EnvConfig.get_choice_class(env_type)
    if not issubclass(config_class, CoTinyVLALiberoEnv):
        raise InputError(f"env_type: {LIBERO_SIM_DIR} builds the cotinyvla LIBERO types, not {env_type!r}")
    return config_class(**env_fields)


@lru_cache(maxsize=1)
def _run_vector_envs(env_type: str, env_fields: str, run_id: str, n_envs: int) -> dict:
    return plugin_config(env_type, json.loads(env_fields)).vector_envs(n_envs)


def run_vector_envs(env_type: str, env_fields: dict, run_id: str, n_envs: int) -> dict:
    """`vector_envs` of one evaluation's config (``run_id``), built once: LeRobot's `envhub` integration calls
    `make_env` again for each task it builds and only reads the vector envs' factories (the robustness suite's
    360 task groups and tasks would build 360 x 360 x ``n_envs`` sub-envs), and the evaluation's sub-envs share
    its recorder."""
    return _run_vector_envs(env_type, json.dumps(env_fields, sort_keys=True), run_id, n_envs)


def envhub_observation(raw_observation: dict) -> dict:
    """LeRobot's `libero` observation of a raw one, in the form LeRobot's `envhub` integration maps to it (its
    generic `canonical_observation`): frames by camera under ``pixels``, the state as ``agent_pos``."""
    observation = lerobot_observation(raw_observation)
    prefix = f"{OBS_IMAGES}."
    converted: dict = {
        "pixels": {key.removeprefix(prefix): image for key, image in observation.items() if key.startswith(prefix)}
    }
    if OBS_STATE in observation:
        converted["agent_pos"] = observation[OBS_STATE]
    return converted


@cache
def protocol_env_class() -> type[gym.Env]:
    """The sub-env class, built on first use: importing LIBERO is slow and needs its config in place."""

    class ProtocolLiberoEnv(libero_task_env_class()):
        """Sub-env ``slot`` of a batch of ``n_envs``: its r-th episode is episode r * n_envs + slot."""

        def __init__(
            self,
            *args,
            recorder: EpisodeRecorder | None = None,
            task_group: str | None = None,
            init_state_task_id: int | None = None,
            first_episode: int = 0,
            **kwargs,
        ):
            super().__init__(*args, **kwargs)
            # The task whose init states and scenes this one starts from (`init_states_from`): its own by default.
            self.init_state_task_id = self.task_id if init_state_task_id is None else init_state_task_id
            if self.init_state_task_id != self.task_id and self._init_states is not None:
                from lerobot.sim.integrations.libero import get_task_init_states

                borrowed = get_task_init_states(kwargs["task_suite"], self.init_state_task_id)
                if borrowed.shape[1:] != self._init_states.shape[1:]:
                    raise InputError(
                        f"init_states_from: task {self.init_state_task_id}'s init states hold "
                        f"{borrowed.shape[1:]} numbers, task {self.task_id}'s scene {self._init_states.shape[1:]}; "
                        "only tasks of one scene share init states"
                    )
                self._init_states = borrowed
            self.suite_name = kwargs["task_suite_name"]
            self.task_group = task_group or self.suite_name  # what lerobot-eval and the records file it under
            self.slot, self.n_envs = self.episode_index, self._reset_stride
            self.first_episode = first_episode
            spaces = {"pixels": self.observation_space["pixels"]}  # the views' shapes, whichever way up
            if "robot_state" in self.observation_space.spaces:
                spaces["agent_pos"] = gym.spaces.Box(-np.inf, np.inf, (8,), np.float32)
            self.observation_space = gym.spaces.Dict(spaces)
            self.recorder = recorder
            self.attached = False
            self.rollouts = 0
            self.episode: int | None = None
            self.seed_used: int | None = None
            self.steps = 0
            self.gripper_gaps: list[float] = []
            self.frames: list[list[np.ndarray]] | None = None

        def reset(self, seed=None, options=None, **kwargs):
            run_episode = self.rollouts * self.n_envs + self.slot
            self.episode = self.first_episode + run_episode
            self.rollouts += 1
            self.init_state_id = self.episode
            # lerobot-eval passes seed + k for its episode k.
            self.seed_used = (
                None
                if seed is None
                else episode_seed(seed - run_episode, self.suite_name, self.init_state_task_id, self.episode)
            )
            raw_observation, info = self.reset_scene(self.seed_used)
            observation = envhub_observation(raw_observation)
            self.steps = 0
            if self.recorder is not None:
                if not self.attached:
                    self.attached = True
                    self.recorder.attach()
                self.recorder.start_episode(self.slot)
                self.gripper_gaps = []
                self.frames = [] if self.recorder.wants_video(self.episode) else None
                self.observe(raw_observation, observation)
            return observation, info

        def step(self, action):
            raw_observation, reward, terminated, truncated, info = super().step(action)
            observation = envhub_observation(raw_observation)
            self.steps += 1
            truncated = not terminated and self.steps >= self._max_episode_steps
            if self.recorder is not None:
                self.observe(raw_observation, observation)
                if terminated or truncated:
                    outcome = self.outcome(bool(info["is_success"]))
                    self.recorder.finish_episode(self.slot, outcome, self.gripper_gaps, self.frames)
                    self.frames = None
            return observation, reward, terminated, truncated, info

        def close(self):
            super().close()
            if self.attached:
                self.attached = False  # LeRobot closes a task's envs after its rollout and all of them at the end
                self.recorder.detach()

        def reset_scene(self, seed: int | None) -> tuple[dict, dict]:
            """LeRobot's reset: the episode's init state, settled; LIBERO's raw observation."""
            return super().reset(seed=seed)

        @property
        def init_state(self) -> int:
            return self.episode % len(self._init_states) if self._init_states is not None else -1

        def outcome(self, success: bool) -> EpisodeOutcome:
            return EpisodeOutcome(
                suite=self.task_group,
                task_id=self.task_id,
                task=self.task_description,
                episode=self.episode,
                init_state=self.init_state,
                init_state_task_id=self.init_state_task_id,
                seed=self.seed_used,
                success=success,
                steps=self.steps,
            )

        def observe(self, raw_observation: dict, observation: dict) -> None:
            self.gripper_gaps.append(panda_finger_gap(raw_observation["robot_state"]["gripper"]["qpos"]))
            if self.frames is not None:  # the views in camera order, upright as the policy sees them
                pixels = observation["pixels"]
                self.frames.append([pixels[self.camera_name_mapping[camera]] for camera in self.camera_name])

    return ProtocolLiberoEnv
