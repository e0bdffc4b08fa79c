"""Recording LIBERO (or Franka Kitchen) episodes of the scripted experts into a LeRobotDataset v3.

Frames and state are taken exactly as lerobot-eval hands them to a policy (LeRobot's LIBERO
observation pipeline: images rotated 180 degrees like the HuggingFaceVLA/libero datasets, state = eef
position, axis-angle, two finger joints), so a policy trained on the recording sees at evaluation what
it saw in training. The dataset is written into a staging folder and moved into place at the end: an
interrupted run leaves no half-written dataset.

Episodes are simulated in worker processes, one per core (`data/expert_episodes.py`), and written
in order. Noisy repeats (DART) push the arm off the expert's path on the approach; the expert corrects
and its clean action is the label. Without them a policy trained on two demonstrations per task
learns *when* the expert closes the gripper rather than *where*: it closes on schedule above a bowl
it has not reached (docs/training.md).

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
from dataclasses import asdict
from functools import partial
from pathlib import Path

from tqdm import tqdm

from lerobot_cotinyvla.data.expert_episodes import (
    EpisodeResult,
    EpisodeRun,
    EpisodeSimulator,
    simulate_episodes,
)
from lerobot_cotinyvla.data.kitchen_expert import SCRIPTS
from lerobot_cotinyvla.data.rule_teacher import plan_units
from lerobot_cotinyvla.data.scripted_expert import ExpertSettings
from lerobot_cotinyvla.envs.kitchen import KITCHEN_ACTIONS, KITCHEN_FPS, KITCHEN_JOINTS, KITCHEN_SUITE, KITCHEN_TASKS
from lerobot_cotinyvla.envs.libero import LIBERO_FPS, PROTOCOL_SEED, THIRD_PERSON_KEY, WRIST_KEY, suite_instructions
from lerobot_cotinyvla.errors import InputError, OutputExistsError
from lerobot_cotinyvla.robot_profiles import FRANKA_KITCHEN, LIBERO_PANDA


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
    return {
        THIRD_PERSON_KEY: dict(image),
        WRIST_KEY: dict(image),
        "observation.state": {"dtype": "float32", "shape": (len(KITCHEN_JOINTS),), "names": list(KITCHEN_JOINTS)},
        "action": {"dtype": "float32", "shape": (len(KITCHEN_ACTIONS),), "names": list(KITCHEN_ACTIONS)},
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


RECORDING_FILE = Path("meta/cotinyvla_recording.json")  # the arguments a recording was made with
DEFAULT_SEED, DEFAULT_ACTION_NOISE = PROTOCOL_SEED, 0.2


def recording_arguments(
    tasks,
    episodes_per_task,
    max_steps,
    image_size,
    seed,
    keep_failures,
    noisy_repeats,
    action_noise,
    *,
    expert,
    fast_render,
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
        "fast_render": fast_render,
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
    workers: int | None = None,
    fast_render: bool = False,
) -> list[EpisodeResult]:
    """Run the expert on each (suite, task_id) and record its episodes into a new dataset at ``root``.

    Episode ``e`` of a task starts from LIBERO's init state ``e`` in the scene lerobot-eval's protocol
    env (`--env.type=cotinyvla_libero`) gives episode ``e`` at ``seed`` (default: the protocol's, PROTOCOL_SEED;
    `envs.libero.episode_seed`) and is followed by ``noisy_repeats`` episodes from the same init state whose executed
    position actions carry correlated noise of standard deviation ``action_noise``. ``expert``: the
    LIBERO expert's settings (default `ExpertSettings()`). ``workers``: simulator processes (default one
    per core); the recording is the same whatever their number. They are spawned, so a script that
    calls this with more than one needs Python's `if __name__ == "__main__":` guard. ``fast_render``:
    LIBERO frames rendered by `envs.libero.render_fast` (evaluate with `--env.fast_render=true`).
    """
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    if noisy_repeats < 0 or (noisy_repeats and not 0 < action_noise <= 1):
        raise InputError(
            f"noisy_repeats={noisy_repeats}, action_noise={action_noise}: expected noisy_repeats >= 0 and, "
            "with repeats, 0 < action_noise <= 1 (the noise's standard deviation in the env's action units)"
        )
    if workers is not None and workers < 1:
        raise InputError(f"workers={workers}: expected at least 1 simulator process")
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
            robot_type=(FRANKA_KITCHEN if kitchen else LIBERO_PANDA).robot_type,
            use_videos=False,
        )
        settings = expert or ExpertSettings()
        runs = [
            EpisodeRun(suite_name, task_id, init_state, repeat)
            for suite_name, task_id in tasks
            for init_state in range(episodes_per_task)
            for repeat in range(1 + noisy_repeats)
        ]
        simulator = partial(
            EpisodeSimulator,
            max_steps=max_steps,
            image_size=image_size,
            seed=seed,
            action_noise=action_noise,
            settings=settings,
            fast_render=fast_render,
        )
        progress = tqdm(total=len(runs), desc="recording demos", unit="episode")
        for result, frames in simulate_episodes(simulator, runs, workers):
            result.kept = result.success or keep_failures
            if result.kept:
                for frame in frames:
                    dataset.add_frame(frame)
                dataset.save_episode()
            results.append(result)
            progress.update()
            progress.write(f"{result.suite}/{result.task_id}: success={result.success} after {result.steps} steps")
            progress.set_postfix(kept=sum(r.kept for r in results))
        progress.close()
        if not any(r.kept for r in results):
            raise RuntimeError("no episode was kept (the expert failed every task); nothing to write")
        dataset.finalize()
        arguments = recording_arguments(
            tasks, episodes_per_task, max_steps, image_size, seed, keep_failures, noisy_repeats, action_noise,
            expert=settings, fast_render=fast_render,
        )  # fmt: skip
        (staging / RECORDING_FILE).write_text(json.dumps(arguments, indent=2) + "\n")
        staging.rename(root)
    finally:
        shutil.rmtree(staging.parent, ignore_errors=True)
    return results
