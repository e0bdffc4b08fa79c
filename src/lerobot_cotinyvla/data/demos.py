"""Recording LIBERO (or Franka Kitchen) episodes of the scripted experts into a LeRobotDataset v3.

Frames and state are taken exactly as lerobot-eval hands them to a policy (LeRobot's LIBERO
observation pipeline: images rotated 180 degrees like the HuggingFaceVLA/libero datasets, state = eef
position, axis-angle, two finger joints), so a policy trained on the recording sees at evaluation what
it saw in training. The dataset is written into a staging folder and moved into place at the end: an
interrupted run leaves no half-written dataset.

Noisy repeats (DART, Laskey et al. 2017) give a policy the states off the expert's path that a
handful of clean demonstrations lack: the arm executes the expert's action plus temporally correlated
noise on the approach (until the expert first closes the gripper: a push while the fingers close or
while a bowl hangs from its rim loses the grasp, and the expert then fails), the expert corrects from
wherever the noise took it, and the dataset's `action` column holds the expert's clean action (the
label), not the executed one. Without them a policy trained on two
demonstrations per task learns *when* the expert closes the gripper rather than *where*: it closes on
schedule above a bowl it has not reached (docs/training.md).

Franka Kitchen episodes (suite `franka_kitchen`, `envs/kitchen.py`) hold the env's observations as
lerobot-eval receives them (both rendered views, the 9 joint positions) and the Kitchen expert's 9
joint velocities; episode ``e`` is the env reset with seed ``e``. Kitchen and LIBERO tasks cannot
share a dataset: their state and action sizes differ.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from lerobot_cotinyvla.data.kitchen_expert import SCRIPTS, KitchenExpert
from lerobot_cotinyvla.data.rule_teacher import plan_units
from lerobot_cotinyvla.data.scripted_expert import ExpertSettings, Phase, PickPlaceExpert
from lerobot_cotinyvla.envs.kitchen import ACTION_DIM, KITCHEN_FPS, KITCHEN_SUITE, KITCHEN_TASKS, KitchenTaskEnv
from lerobot_cotinyvla.envs.libero import make_task_env, policy_observation, suite_instructions
from lerobot_cotinyvla.errors import InputError, OutputExistsError

THIRD_PERSON_KEY = "observation.images.image"
WRIST_KEY = "observation.images.image2"
LIBERO_FPS = 20
# Per-step correlation of the noise added in noisy repeats: a drift over ~10 steps (0.5 s) that the
# expert has to correct, rather than white noise that the controller averages away.
NOISE_CORRELATION = 0.9


def libero_features(image_size: int) -> dict:
    image = {"dtype": "image", "shape": (image_size, image_size, 3), "names": ["height", "width", "channel"]}
    return {
        THIRD_PERSON_KEY: dict(image),
        WRIST_KEY: dict(image),
        "observation.state": {
            "dtype": "float32",
            "shape": (8,),
            "names": ["x", "y", "z", "ax", "ay", "az", "f1", "f2"],
        },
        "action": {"dtype": "float32", "shape": (7,), "names": ["dx", "dy", "dz", "drx", "dry", "drz", "gripper"]},
    }


def kitchen_features(image_size: int) -> dict:
    image = {"dtype": "image", "shape": (image_size, image_size, 3), "names": ["height", "width", "channel"]}
    joints = [f"joint{i}" for i in range(1, 8)] + ["finger_right", "finger_left"]
    return {
        THIRD_PERSON_KEY: dict(image),
        WRIST_KEY: dict(image),
        "observation.state": {"dtype": "float32", "shape": (len(joints),), "names": joints},
        "action": {"dtype": "float32", "shape": (ACTION_DIM,), "names": [f"{name}_velocity" for name in joints]},
    }


def expert_task_ids(suite_name: str) -> list[int]:
    """Tasks of a suite an expert can attempt: LIBERO's single pick-and-places, Kitchen's scripted sub-tasks."""
    if suite_name == KITCHEN_SUITE:
        return [task_id for task_id, (name, _) in enumerate(KITCHEN_TASKS) if name in SCRIPTS]
    ids = []
    for task_id, instruction in enumerate(suite_instructions(suite_name)):
        units = plan_units(instruction)
        if len(units) == 1 and units[0][0].text.startswith("reach the ") and len(units[0]) == 6:
            ids.append(task_id)
    return ids


def success_table(results: Sequence[EpisodeResult]) -> str:
    """Markdown table of success per task, of the expert's episodes or of anything with the same four
    fields (suite, task_id, instruction, success), such as a policy's closed-loop episodes."""
    by_task: dict[tuple[str, int], list[EpisodeResult]] = {}
    for result in results:
        by_task.setdefault((result.suite, result.task_id), []).append(result)
    lines = ["| suite | task | instruction | success |", "|---|---|---|---|"]
    for (suite, task_id), episodes in sorted(by_task.items()):
        wins = sum(e.success for e in episodes)
        lines.append(f"| {suite} | {task_id} | {episodes[0].instruction} | {wins}/{len(episodes)} |")
    total = sum(r.success for r in results)
    lines.append(f"| all | | | {total}/{len(results)} ({100 * total / max(1, len(results)):.0f}%) |")
    return "\n".join(lines)


@dataclass
class EpisodeResult:
    suite: str
    task_id: int
    instruction: str
    success: bool
    steps: int
    kept: bool
    init_state: int
    action_noise: float


def _frame_uint8(image: torch.Tensor) -> np.ndarray:
    return (image[0].permute(1, 2, 0).clamp(0, 1) * 255).round().to(torch.uint8).numpy()


RECORDING_FILE = Path("meta/cotinyvla_recording.json")  # the arguments a recording was made with
DEFAULT_SEED, DEFAULT_ACTION_NOISE = 0, 0.2


def recording_arguments(
    tasks, episodes_per_task, max_steps, image_size, seed, keep_failures, noisy_repeats, action_noise, expert
) -> dict:
    """What `record_demos` writes to RECORDING_FILE (JSON types), so a later run can tell whether the
    recording it finds is the one its own arguments would make."""
    return {
        "tasks": [[suite, int(task_id)] for suite, task_id in tasks],
        "episodes_per_task": episodes_per_task,
        "max_steps": max_steps,
        "image_size": image_size,
        "seed": seed,
        "keep_failures": keep_failures,
        "noisy_repeats": noisy_repeats,
        "action_noise": action_noise if noisy_repeats else None,
        "expert": asdict(expert),
    }


def check_recording_matches(root: Path, expected: dict) -> None:
    """Refuse a recording made with other arguments than ``expected`` (`recording_arguments`), naming them."""
    path = Path(root) / RECORDING_FILE
    if not path.is_file():
        raise InputError(
            f"{root}: no {RECORDING_FILE}, so not known to match this run's arguments; remove it or choose a new folder"
        )
    found = json.loads(path.read_text())
    differences = [
        f"{name}: recorded {found.get(name)!r}, asked {value!r}"
        for name, value in expected.items()
        if found.get(name) != value
    ]
    if differences:
        raise InputError(
            f"{root} was recorded with other arguments ({'; '.join(differences)}); remove it or choose a new folder"
        )


def record_demos(
    root: str | Path,
    tasks: list[tuple[str, int]],
    *,
    episodes_per_task: int = 1,
    max_steps: int = 220,
    image_size: int = 128,
    seed: int = DEFAULT_SEED,
    keep_failures: bool = False,
    repo_id: str = "local/cotinyvla_libero_demos",
    noisy_repeats: int = 0,
    action_noise: float = DEFAULT_ACTION_NOISE,
    expert: ExpertSettings | None = None,
) -> list[EpisodeResult]:
    """Run the expert on each (suite, task_id) and record its episodes into a new dataset at ``root``.

    Episode ``e`` of a task starts from LIBERO's init state ``e`` (as lerobot-eval's episode ``e``
    does) and is followed by ``noisy_repeats`` episodes from the same init state whose executed
    position actions carry correlated noise of standard deviation ``action_noise``. ``expert``: the
    LIBERO expert's settings (default `ExpertSettings()`).
    """
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    if noisy_repeats < 0 or (noisy_repeats and not 0 < action_noise <= 1):
        raise InputError(
            f"noisy_repeats={noisy_repeats}, action_noise={action_noise}: expected noisy_repeats >= 0 and, "
            "with repeats, 0 < action_noise <= 1 (the noise's standard deviation in the env's action units)"
        )
    kitchen = {suite == KITCHEN_SUITE for suite, _ in tasks}
    if len(kitchen) > 1:
        raise InputError(
            f"tasks: {KITCHEN_SUITE} and LIBERO tasks have different state and action sizes; record them into "
            "separate datasets"
        )
    kitchen = kitchen == {True}
    if kitchen and noisy_repeats:
        raise InputError(f"noisy_repeats: {KITCHEN_SUITE} episodes are recorded clean only; got {noisy_repeats}")
    root = Path(root)
    if root.exists():
        raise OutputExistsError(f"{root} exists; choose a new dataset folder or remove it")
    root.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{root.name}.partial-", dir=root.parent)) / "dataset"
    results: list[EpisodeResult] = []
    try:
        dataset = LeRobotDataset.create(
            repo_id=repo_id,
            fps=KITCHEN_FPS if kitchen else LIBERO_FPS,
            features=kitchen_features(image_size) if kitchen else libero_features(image_size),
            root=staging,
            robot_type="franka_panda",
            use_videos=False,
        )
        runs = [(init_state, noise) for init_state in range(episodes_per_task) for noise in range(1 + noisy_repeats)]
        progress = tqdm(total=len(tasks) * len(runs), desc="recording demos", unit="episode")
        settings = expert or ExpertSettings()
        record = partial(_record_episode, dataset, max_steps=max_steps, keep_failures=keep_failures, settings=settings)
        for suite_name, task_id in tasks:
            if kitchen:
                env = KitchenTaskEnv(task_id, image_size=image_size, episode_length=max_steps)
            else:
                env, env_preprocessor = make_task_env(suite_name, task_id, image_size)
            try:
                for init_state, repeat in runs:
                    noise = np.random.default_rng([seed, task_id, init_state, repeat]) if repeat else None
                    if kitchen:
                        results.append(_record_kitchen_episode(dataset, env, init_state, keep_failures))
                    else:
                        noise_std = action_noise if repeat else 0.0
                        results.append(record(env, env_preprocessor, suite_name, task_id, init_state, noise_std, noise))
                    progress.update()
                    last = results[-1]
                    progress.write(f"{last.suite}/{last.task_id}: success={last.success} after {last.steps} steps")
                    progress.set_postfix(kept=sum(r.kept for r in results))
            finally:
                env.close()
        progress.close()
        if not any(r.kept for r in results):
            raise RuntimeError("no episode was kept (the expert failed every task); nothing to write")
        dataset.finalize()
        arguments = recording_arguments(
            tasks, episodes_per_task, max_steps, image_size, seed, keep_failures, noisy_repeats, action_noise, settings
        )
        (staging / RECORDING_FILE).write_text(json.dumps(arguments, indent=2) + "\n")
        staging.rename(root)
    finally:
        shutil.rmtree(staging.parent, ignore_errors=True)
    return results


def privileged_state(simulator, target: str) -> dict:
    """The simulator's observation dict, plus the position of a target that is not an object.

    Objects come with `<name>_pos`; targets such as `flat_stove_1_cook_region` are sites, fixtures such
    as `desk_caddy_1` are bodies (`<name>_main`).
    """
    state = simulator._get_observations()
    if f"{target}_pos" not in state:
        model, data = simulator.sim.model, simulator.sim.data
        if target in model.site_names:
            state[target] = np.array(data.site_xpos[model.site_name2id(target)])
        else:
            body = target if target in model.body_names else f"{target}_main"
            state[target] = np.array(data.body_xpos[model.body_name2id(body)])
    return state


def _save_or_drop(dataset, kept: bool) -> None:
    if kept:
        dataset.save_episode()
    else:
        dataset.clear_episode_buffer()


def _record_kitchen_episode(dataset, env: KitchenTaskEnv, episode: int, keep_failures: bool) -> EpisodeResult:
    raw, _ = env.reset(seed=episode)
    expert = KitchenExpert(env.model, env.data, env.task)
    success, steps, done = False, 0, False
    while not done:
        action = expert.act().astype(np.float32)
        dataset.add_frame(
            {
                THIRD_PERSON_KEY: raw["pixels"]["image"],
                WRIST_KEY: raw["pixels"]["image2"],
                "observation.state": raw["agent_pos"].astype(np.float32),
                "action": action,
                "task": env.task_description,
            }
        )
        raw, _, terminated, truncated, info = env.step(action)
        steps += 1
        success, done = info["is_success"], terminated or truncated
    _save_or_drop(dataset, success or keep_failures)
    return EpisodeResult(
        KITCHEN_SUITE, env.task_id, env.task_description, success, steps, success or keep_failures, episode, 0.0
    )


def _record_episode(
    dataset,
    env,
    env_preprocessor,
    suite_name: str,
    task_id: int,
    init_state: int,
    noise_std: float,
    noise_rng,
    *,
    max_steps: int,
    keep_failures: bool,
    settings: ExpertSettings,
):
    env.init_state_id = init_state
    raw, _ = env.reset(seed=init_state)
    simulator = env._env.env  # robosuite env under LIBERO's wrapper: privileged object poses for the expert
    expert = PickPlaceExpert.for_env(simulator, settings)
    success = False
    steps = 0
    drift = np.zeros(3)
    for step in range(1, max_steps + 1):
        steps = step
        observation = policy_observation(raw, env_preprocessor)
        action = expert.act(privileged_state(simulator, expert.target_name))
        executed = action
        if noise_rng is not None and expert.phase < Phase.CLOSE:
            innovation = noise_rng.normal(0.0, noise_std * np.sqrt(1 - NOISE_CORRELATION**2), 3)
            drift = NOISE_CORRELATION * drift + innovation
            executed = action.copy()
            executed[:3] = np.clip(action[:3] + drift, -1.0, 1.0)
        dataset.add_frame(
            {
                THIRD_PERSON_KEY: _frame_uint8(observation[THIRD_PERSON_KEY]),
                WRIST_KEY: _frame_uint8(observation[WRIST_KEY]),
                "observation.state": observation["observation.state"][0].numpy().astype(np.float32),
                "action": action,
                "task": env.task_description,
            }
        )
        raw, _, terminated, _, info = env.step(executed)
        if info.get("is_success", False):
            success = True
            break
        if terminated:
            break
    kept = success or keep_failures
    _save_or_drop(dataset, kept)
    return EpisodeResult(suite_name, task_id, env.task_description, success, steps, kept, init_state, noise_std)
