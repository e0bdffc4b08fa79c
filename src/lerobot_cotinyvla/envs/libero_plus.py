"""LIBERO-Plus through LeRobot's `--env.type=libero_plus`: task metadata, shard configs, and the merge of shards.

LIBERO-Plus has 10,030 perturbed tasks over the four suites, one rollout each (the official protocol).
A run is split into shards, each a task-id range of one suite that one `lerobot-eval` process (or
machine) runs from its own config file (`write_shard_configs`); `merge_shards` turns the shards'
`eval_info.json` files into one run for `cotinyvla report`, which then has per suite, per axis and per
difficulty level tables (`report/axes.py`). A task missing from the shards, or run by two of them,
stops the merge with the task ids.

The metadata is LIBERO-Plus's `task_classification.json` (per suite, `{id, name, category,
difficulty_level}`, `id` being LeRobot's `task_id` + 1): read from the installed LIBERO-plus package
(`libero/libero/benchmark/`), or from a path given. Some Goal light tasks have no level.
"""

from __future__ import annotations

import importlib.util
import json
from dataclasses import dataclass
from pathlib import Path

import yaml

from lerobot_cotinyvla.atomic_files import replace_atomically
from lerobot_cotinyvla.envs.libero import LIBERO_SUITES, PROTOCOL_EPISODE_LENGTHS, PROTOCOL_SEED
from lerobot_cotinyvla.errors import InputError, InputNotFoundError, OutputExistsError
from lerobot_cotinyvla.eval.run_folder import eval_info_file

METADATA_FILE = "task_classification.json"
# LIBERO-Plus's seven perturbation axes (the offline suite and the report use the same), in the paper's column
# order, each with its category name in the task metadata.
CATEGORY_OF_AXIS = {
    "camera": "Camera Viewpoints",
    "robot": "Robot Initial States",
    "language": "Language Instructions",
    "light": "Light Conditions",
    "background": "Background Textures",
    "noise": "Sensor Noise",
    "layout": "Objects Layout",
}
AXES = tuple(CATEGORY_OF_AXIS)
AXIS_OF_CATEGORY = {category: axis for axis, category in CATEGORY_OF_AXIS.items()}
LEVELS = range(1, 6)  # difficulty levels


@dataclass(frozen=True)
class PerturbedTask:
    suite: str
    task_id: int  # LeRobot's task_id: the metadata's id - 1
    name: str
    axis: str  # short name (camera, robot, language, light, background, noise, layout)
    level: int | None  # difficulty 1-5; None where the metadata has none


def installed_metadata() -> Path | None:
    """The metadata file of an installed LIBERO-plus (it installs as the module `libero`), if there is one."""
    spec = importlib.util.find_spec("libero")
    for location in (spec.submodule_search_locations or []) if spec else []:
        candidate = Path(location) / "libero" / "benchmark" / METADATA_FILE
        if candidate.is_file():
            return candidate
    return None


def load_task_metadata(path: str | Path | None = None) -> dict[str, list[PerturbedTask]]:
    """Every perturbed task per suite, in task order, checked entry by entry."""
    file = Path(path) if path is not None else installed_metadata()
    if file is None or not file.is_file():
        raise InputNotFoundError(
            f"LIBERO-Plus task metadata: {file or 'no installed LIBERO-plus'}; pass --metadata with LIBERO-plus's "
            f"{METADATA_FILE} (libero/libero/benchmark/ in its repository)"
        )
    raw = json.loads(file.read_text())
    suites = {}
    for suite in LIBERO_SUITES:
        entries = raw.get(suite)
        if not isinstance(entries, list) or not entries:
            raise InputError(f"{file}: {suite}: expected a list of tasks")
        tasks = []
        for index, entry in enumerate(entries):
            where = f"{file}: {suite}[{index}]"
            if entry.get("id") != index + 1:
                raise InputError(
                    f"{where}.id: expected {index + 1} (ids count 1.. in task order), got {entry.get('id')}"
                )
            if entry.get("category") not in AXIS_OF_CATEGORY:
                raise InputError(
                    f"{where}.category: expected one of {sorted(AXIS_OF_CATEGORY)}, got {entry.get('category')!r}"
                )
            level = entry.get("difficulty_level")
            if level is not None and level not in LEVELS:
                raise InputError(f"{where}.difficulty_level: expected 1-5 or none, got {level!r}")
            tasks.append(PerturbedTask(suite, index, entry["name"], AXIS_OF_CATEGORY[entry["category"]], level))
        suites[suite] = tasks
    return suites


def shard_ranges(n_tasks: int, shards: int) -> list[range]:
    """``shards`` contiguous task-id ranges covering 0..n_tasks-1, sizes differing by at most one."""
    if not 1 <= shards <= n_tasks:
        raise InputError(f"shards: expected 1 to {n_tasks} (the suite's tasks), got {shards}")
    bounds = [round(i * n_tasks / shards) for i in range(shards + 1)]
    return [range(a, b) for a, b in zip(bounds, bounds[1:], strict=False)]


def write_shard_configs(
    suite: str, shards: int, out: str | Path, metadata: dict[str, list[PerturbedTask]], image_size: int = 256
) -> list[Path]:
    """One `lerobot-eval --config_path` file per shard of ``suite``; existing files are never replaced."""
    if suite not in LIBERO_SUITES:
        raise InputError(f"suite: expected one of {list(LIBERO_SUITES)}, got {suite!r}")
    out = Path(out)
    paths = [out / f"{suite}_shard{index:03d}.yaml" for index in range(shards)]
    existing = [str(p) for p in paths if p.exists()]
    if existing:
        raise OutputExistsError(f"shard configs exist: {existing[:3]}; choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    for path, task_ids in zip(paths, shard_ranges(len(metadata[suite]), shards), strict=True):
        config = {
            "env": {
                "type": "libero_plus",
                "task": suite,
                "task_ids": list(task_ids),
                "episode_length": PROTOCOL_EPISODE_LENGTHS[suite],
                "observation_height": image_size,
                "observation_width": image_size,
            },
            "eval": {"n_episodes": 1, "batch_size": 1},
            "seed": PROTOCOL_SEED,
        }
        header = f"# LIBERO-Plus {suite}, tasks {task_ids.start}-{task_ids.stop - 1}: one rollout per task.\n"
        path.write_text(header + yaml.safe_dump(config, sort_keys=False, default_flow_style=None))
    return paths


def merge_shards(shard_runs: list[str | Path], out: str | Path, metadata: dict[str, list[PerturbedTask]]) -> Path:
    """One `eval_info.json` from the shards' (lerobot-eval's format), each task tagged with its axis and level.

    Every task of every suite the shards touch must be there exactly once. Nothing is written unless the merge
    is whole; an existing merged file is never replaced.
    """
    target = Path(out) / "eval_info.json"
    if target.exists():
        raise OutputExistsError(f"{target} exists; choose another --out")
    tasks: dict[tuple[str, int], dict] = {}
    source: dict[tuple[str, int], str] = {}
    for shard in shard_runs:
        file = eval_info_file(shard)
        if not file.is_file():
            raise InputNotFoundError(f"{file}: no such file; expected a shard's lerobot-eval output folder")
        for entry in json.loads(file.read_text()).get("per_task", []):
            key = (entry.get("task_group"), entry.get("task_id"))
            if key[0] not in metadata:
                raise InputError(f"{file}: task_group {key[0]!r} is not a LIBERO-Plus suite ({list(metadata)})")
            if key in tasks:
                raise InputError(f"{key[0]} task {key[1]} is in two shards: {source[key]} and {file}")
            tasks[key], source[key] = entry, str(file)
    for suite in sorted({suite for suite, _ in tasks}):
        missing = [t.task_id for t in metadata[suite] if (suite, t.task_id) not in tasks]
        extra = sorted(task_id for s, task_id in tasks if s == suite and task_id >= len(metadata[suite]))
        if missing or extra:
            raise InputError(
                f"{suite}: the shards miss task ids {_ranges(missing) or 'none'} and have unknown ids "
                f"{_ranges(extra) or 'none'} of 0-{len(metadata[suite]) - 1}"
            )
    per_task = []
    for suite, task_id in sorted(tasks, key=lambda k: (LIBERO_SUITES.index(k[0]), k[1])):
        task = metadata[suite][task_id]
        per_task.append(
            {**tasks[suite, task_id], "perturbation": {"name": task.name, "axis": task.axis, "level": task.level}}
        )
    info = {"per_task": per_task, **_aggregates(per_task), "merged_from": [str(s) for s in shard_runs]}
    target.parent.mkdir(parents=True, exist_ok=True)
    replace_atomically(target, (json.dumps(info, indent=2) + "\n").encode())
    return target


def _aggregates(per_task: list[dict]) -> dict:
    """per_group and overall as lerobot-eval writes them, from the tasks' successes."""
    groups: dict[str, list[bool]] = {}
    for entry in per_task:
        groups.setdefault(entry["task_group"], []).extend(entry["metrics"]["successes"])

    def aggregate(successes: list[bool]) -> dict:
        return {"pc_success": 100 * sum(successes) / len(successes), "n_episodes": len(successes)}

    return {
        "per_group": {suite: aggregate(s) for suite, s in groups.items()},
        "overall": aggregate([s for successes in groups.values() for s in successes]),
    }


def _ranges(ids: list[int]) -> str:
    """3, 4, 5, 9 -> "3-5, 9"; long lists end with the count of the rest."""
    spans, ids = [], sorted(ids)
    for task_id in ids:
        if spans and task_id == spans[-1][1] + 1:
            spans[-1][1] = task_id
        else:
            spans.append([task_id, task_id])
    text = [f"{a}-{b}" if a != b else str(a) for a, b in spans]
    return ", ".join(text[:8]) + (f" (+{len(text) - 8} more spans)" if len(text) > 8 else "")
