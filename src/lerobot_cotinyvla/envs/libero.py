"""Running LeRobot's LIBERO environment offline: asset and config set-up, single-task envs.

`hf-libero` asks an interactive question on first import unless `$LIBERO_CONFIG_PATH/config.yaml`
exists, and downloads its meshes unless `~/.cache/libero/assets` holds them. `prepare_libero` writes
the config and links an offline asset folder (e.g. `../shared/libero-assets`) into place.
"""

from __future__ import annotations

import importlib.util
import os
import uuid
import zlib
from contextlib import contextmanager, nullcontext
from functools import cache
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
import yaml
from lerobot.envs.configs import LiberoEnvConfig
from lerobot.utils.constants import OBS_IMAGES

from lerobot_cotinyvla.errors import InputError, InputNotFoundError

LIBERO_ASSETS_ENV = "COTINYVLA_LIBERO_ASSETS"
LIBERO_CACHE_ASSETS = Path("~/.cache/libero/assets").expanduser()


def prepare_libero(assets: str | Path | None = None) -> None:
    """Write LIBERO's config and link the assets; renders with Mesa EGL unless MUJOCO_GL is set."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
    assets = assets or os.environ.get(LIBERO_ASSETS_ENV)
    if assets is not None:
        assets = Path(assets).resolve()
        if not (assets / "stable_scanned_objects").is_dir():
            raise InputNotFoundError(f"{assets}: not a LIBERO asset folder (no stable_scanned_objects/)")
        LIBERO_CACHE_ASSETS.parent.mkdir(parents=True, exist_ok=True)
        linked = LIBERO_CACHE_ASSETS.is_symlink()
        if (linked and LIBERO_CACHE_ASSETS.resolve() != assets) or not (linked or LIBERO_CACHE_ASSETS.exists()):
            link = LIBERO_CACHE_ASSETS.with_name(f".assets-{uuid.uuid4().hex}")
            link.symlink_to(assets, target_is_directory=True)
            link.replace(LIBERO_CACHE_ASSETS)  # atomic: a process reading the assets beside this one never misses them
    config_dir = Path(os.environ.get("LIBERO_CONFIG_PATH", "~/.libero")).expanduser()
    config_file = config_dir / "config.yaml"
    if not config_file.exists():
        package = Path(importlib.util.find_spec("libero").submodule_search_locations[0]) / "libero"
        config_dir.mkdir(parents=True, exist_ok=True)
        partial = config_dir / f".config-{uuid.uuid4().hex}.yaml"
        partial.write_text(
            yaml.safe_dump(
                {
                    "benchmark_root": str(package),
                    "bddl_files": str(package / "bddl_files"),
                    "init_states": str(package / "init_files"),
                    "datasets": str(package.parent / "datasets"),
                    "assets": str(LIBERO_CACHE_ASSETS),
                }
            )
        )
        partial.replace(config_file)  # another process starting beside this one reads a whole file or none


LIBERO_SUITES = ("libero_spatial", "libero_object", "libero_goal", "libero_10")
# The suites whose tasks share one scene: their BDDL files differ only in the language line, the object of
# interest and the goal predicate, so one task's init states are states of another's scene
# (`--env.init_states_from`) and only the instruction tells two tasks' episodes apart.
ONE_SCENE_SUITES = ("libero_goal",)
# The paper's step budget per suite, in LIBERO_SUITES' order (OpenVLA-OFT's caps): where its protocol cuts a
# failed episode, on standard LIBERO, LIBERO-Plus and the offline robustness suite alike. LeRobot's own
# `TASK_SUITE_MAX_STEPS`, what `--env.type=libero` cuts at without an `episode_length`, allows libero_spatial more.
PROTOCOL_EPISODE_LENGTHS = dict(zip(LIBERO_SUITES, (220, 280, 300, 520), strict=True))
# LIBERO's control rate, LeRobot's `libero` default (robosuite's default control frequency): a recorded row and
# an executed action are one control step.
LIBERO_FPS = LiberoEnvConfig.fps
# The feature keys of LIBERO's two views, as LeRobot's LIBERO integration names them (its default
# `camera_name_mapping` under `observation.images.`) and its public datasets do.
THIRD_PERSON_KEY = f"{OBS_IMAGES}.image"
WRIST_KEY = f"{OBS_IMAGES}.image2"
# The evaluation seed of the paper's protocol (`configs/env/*.yaml`), and of the recordings `cotinyvla demos` makes.
PROTOCOL_SEED = 7


def episode_seed(seed: int, suite: str, task_id: int, episode: int) -> int:
    """The seed of episode ``episode`` of a task, from a run's seed (the protocol's: PROTOCOL_SEED).

    A LIBERO scene is its init state *and* its seed: the init state sets every joint, but the fixtures
    without one (the cabinet, the stove, the caddy) are placed at reset by robosuite's placement sampler,
    from the seed. The evaluation protocol and the recorder both seed episode k this way, so a checkpoint
    evaluated on the init states it was trained on sees the scenes it was trained on.
    """
    return int(np.random.SeedSequence([seed, zlib.crc32(suite.encode()), task_id, episode]).generate_state(1)[0])


# The verb phrases LIBERO's instructions start with: what a paraphrase (`data/paraphrase.py`) and a held-out
# rewrite (`held_out_language.py`) replace.
LIBERO_VERBS = ("pick up", "put", "open", "turn on", "push")


def leading_verb(instruction: str) -> str:
    """The verb phrase of LIBERO_VERBS an instruction starts with."""
    for verb in sorted(LIBERO_VERBS, key=len, reverse=True):
        if instruction.startswith(verb + " "):
            return verb
    raise InputError(f"instruction {instruction!r} starts with none of LIBERO's verbs {list(LIBERO_VERBS)}")


def libero_suite(suite_name: str):
    """A suite of the installed LIBERO benchmark by name (LIBERO's config must be in place: `prepare_libero`)."""
    from libero.libero import benchmark

    suites = benchmark.get_benchmark_dict()
    if suite_name not in suites:
        raise InputError(f"task: {suite_name!r} is no LIBERO suite; expected one of {sorted(suites)}")
    return suites[suite_name]()


def suite_instructions(suite_name: str) -> list[str]:
    """The instructions of a LIBERO suite, in task order, from the installed benchmark."""
    prepare_libero()
    suite = libero_suite(suite_name)
    return [suite.get_task(i).language for i in range(suite.n_tasks)]


def task_env_settings(suite_name: str, task_id: int, image_size: int) -> dict:
    """The arguments of LeRobot's `LiberoEnv` for one task: both cameras at ``image_size``, the 8-dim state."""
    return dict(
        task_suite=libero_suite(suite_name),
        task_id=task_id,
        task_suite_name=suite_name,
        camera_name="agentview_image,robot0_eye_in_hand_image",
        obs_type="pixels_agent_pos",
        observation_height=image_size,
        observation_width=image_size,
    )


def make_task_env(suite_name: str, task_id: int, image_size: int, fast_render: bool = False):
    """LeRobot's gym LIBERO env for one task (`task_env_settings`; `fast_render` as in `libero_task_env_class`),
    returning LIBERO's raw observations (`policy_observation` converts them)."""
    prepare_libero()
    return libero_task_env_class()(**task_env_settings(suite_name, task_id, image_size), fast_render=fast_render)


def render_fast(robosuite_env) -> None:
    """Turn off multisampling and reflections in a robosuite env's offscreen renderer (until its next hard reset).

    Without a GPU, MuJoCo renders through Mesa's software EGL, where a LIBERO frame costs the same at
    64x64 as at full size: its 4x multisampled buffer and the second pass that mirrors the scene in the
    table's reflective material dominate; without both, an env step costs a fraction of LIBERO's
    (benchmarks/results/libero_render_cpu.md). The frames differ from LIBERO's at edges and on the table's
    sheen, so a policy is evaluated the way its demonstrations were rendered.
    """
    import mujoco

    context, model = robosuite_env.sim._render_context_offscreen, robosuite_env.sim.model
    context.gl_ctx.make_current()
    if model.vis.quality.offsamples:  # the sample count is read when the GPU-side context is made
        model.vis.quality.offsamples = 0
        context.con.free()
        context._set_mujoco_context_and_buffers()
    context.scn.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0


@contextmanager
def frames_not_rendered(sim):
    """Camera renders of a robosuite ``sim`` give blank frames until the block ends; its physics runs as ever.

    LeRobot's reset renders both cameras at each of about 15 observation refreshes (three in robosuite's hard
    reset, the init state's, one per settle step), and only the last settle step's frames reach the policy.
    Without a GPU a render costs about a tenth of a second. Rendering changes no simulation state, so the init
    state and all settle steps but the last can go unrendered and every observation stays as it was
    (benchmarks/results/libero_reset_cpu.md: later resets 1.59-1.77x faster, every observation equal).
    """

    def blank(width=None, height=None, *, depth=False, **_):  # robosuite also passes camera_name
        frame = np.zeros((height, width, 3), dtype=np.uint8)
        return (frame, np.zeros((height, width), dtype=np.float32)) if depth else frame

    sim.render = blank  # this sim only (a hard reset builds the next); robosuite's MjSim.render again after
    try:
        yield
    finally:
        del sim.render


@cache
def libero_task_env_class() -> type:
    """LeRobot's `LiberoEnv` with an optional fast renderer and a cheaper reset, built on first use (importing
    LIBERO is slow and needs its config in place)."""
    from lerobot.sim.integrations.libero import LiberoEnv, get_libero_dummy_action
    from libero.libero.envs import OffScreenRenderEnv

    class LiberoTaskEnv(LiberoEnv):
        """LeRobot's `LiberoEnv`, observation for observation, with a cheaper start and reset.

        ``fast_render``: every episode from its first frame rendered by `render_fast` (LIBERO's hard reset
        builds a new renderer, so it is set again after each reset).
        """

        def __init__(self, *args, fast_render: bool = False, **kwargs):
            super().__init__(*args, **kwargs)
            self.fast_render = fast_render

        def _ensure_env(self) -> None:
            """LeRobot's LIBERO env, without the hard reset LeRobot runs right after building it: every `reset`
            starts with a hard reset of its own, which builds the scene again after seeding."""
            if self._env is None and self.hard_reset:
                self._env = OffScreenRenderEnv(
                    bddl_file_name=self._task_bddl_file,
                    camera_heights=self.observation_height,
                    camera_widths=self.observation_width,
                    control_freq=self.control_freq,
                    hard_reset=True,
                )
            super()._ensure_env()

        def reset(self, seed=None, **kwargs):
            """LeRobot's reset (seed, LIBERO's reset, the init state, `num_steps_wait` no-op steps to settle, the
            control mode), rendering only the frames it returns (`frames_not_rendered`)."""
            self._ensure_env()
            gym.Env.reset(self, seed=seed)
            self._env.seed(seed)
            raw_observation = self._env.reset()
            rendered_steps = 0 if self.fast_render else min(1, self.num_steps_wait)  # the last settle step's
            settled_unseen = self.num_steps_wait - rendered_steps
            with frames_not_rendered(self._env.env.sim) if self.fast_render or settled_unseen else nullcontext():
                if self.init_states and self._init_states is not None:
                    init_state = self._init_states[self.init_state_id % len(self._init_states)]
                    raw_observation = self._env.set_init_state(init_state)
                    self.init_state_id += self._reset_stride
                for _ in range(settled_unseen):
                    raw_observation, *_ = self._env.step(get_libero_dummy_action())
            for _ in range(rendered_steps):
                raw_observation, *_ = self._env.step(get_libero_dummy_action())
            if self.control_mode not in ("absolute", "relative"):
                raise ValueError(f"control_mode: expected 'absolute' or 'relative', got {self.control_mode!r}")
            for robot in self._env.robots:
                robot.controller.use_delta = self.control_mode == "relative"
            if self.fast_render:
                render_fast(self._env.env)
                raw_observation = self._env.env._get_observations(force_update=True)
            return self._format_raw_obs(raw_observation), {"is_success": False}

    return LiberoTaskEnv


def lerobot_observation(raw_observation: dict) -> dict[str, np.ndarray]:
    """A raw LIBERO observation with LeRobot's keys, as LeRobot's `libero` integration maps it
    (`canonical_observation`): (H, W, 3) uint8 frames turned upright (LIBERO renders upside down), and the
    8-dim state of end-effector position, axis-angle and the two finger joints."""
    from lerobot.sim.integrations.libero import canonical_observation

    return canonical_observation(raw_observation)


def policy_observation(raw_observation: dict) -> dict[str, torch.Tensor]:
    """A raw LIBERO observation the way lerobot-eval hands it to a policy (`prepare_canonical_observation`):
    (1, C, H, W) float frames in [0, 1], the (1, 8) state."""
    from lerobot.envs.utils import prepare_canonical_observation

    batch = {key: value[None] for key, value in lerobot_observation(raw_observation).items()}
    return prepare_canonical_observation(batch)
