"""A `lerobot-eval` run read back episode by episode: the records every table of `cotinyvla report` is computed from.

The input is what `lerobot-eval` writes for any policy, ``eval_info.json``: its ``per_task`` list keeps every
episode's success, so every table is recomputed from episodes and never from the aggregates ``pc_success``
(which carry no interval and cannot be paired). Episode k of a task is the k-th entry of its ``successes``, with
``--eval.batch_size=1`` the episode from init state k: that is what a paired comparison matches on.

A task of a run merged from LIBERO-Plus shards carries its perturbation axis and level (`envs/libero_plus.py`), a
task group of the offline robustness suite names them (`envs/perturbations.py`); both become fields of the
task's episodes. A run evaluated with ``--env.records_dir=OUTPUT_DIR/records`` also has per-episode records
(`eval/episode_records.py`) beside its ``eval_info.json``, joined to its episodes exactly (every episode has one
record, with the same success).
"""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from lerobot_cotinyvla.envs.libero_plus import AXES
from lerobot_cotinyvla.envs.perturbations import parse_task_group
from lerobot_cotinyvla.errors import InputError
from lerobot_cotinyvla.eval.episode_records import RECORDS_FILE, read_records
from lerobot_cotinyvla.eval.run_folder import RECORDS_FOLDER, eval_info_file

LIBERO_PLUS, OFFLINE_SUITE = "libero_plus", "offline_suite"  # the benchmarks a perturbed episode can come from
RECORD_FIELDS = ("suite", "task_id", "episode", "init_state", "success", "plan", "plan_steps", "chunks")


@dataclass(frozen=True)
class Episode:
    suite: str
    task_id: int
    index: int  # position in the task's `successes`: the init state with --eval.batch_size=1
    success: bool
    axis: str | None = None  # the task's perturbation axis and difficulty level, in runs that have them
    level: int | None = None
    benchmark: str | None = None  # LIBERO_PLUS (merged shards) or OFFLINE_SUITE (`cotinyvla_libero_robust`)


@dataclass(frozen=True)
class EvalRun:
    name: str  # the path as given, so two runs from folders with the same name stay apart
    path: Path  # the eval_info.json read
    episodes: tuple[Episode, ...]
    records: tuple[dict, ...] = ()  # per episode, in the order of ``episodes``; empty without records


def load_run(path: str | Path) -> EvalRun:
    """The episodes of a `lerobot-eval` output folder (or its ``eval_info.json``), checked field by field.

    Every inconsistency is an error rather than a table that looks right: a field missing or of the wrong type, a
    task listed twice (two runs merged by hand), a task without episodes, and ``n_episodes`` aggregates that
    disagree with the episodes listed (a file cut short or edited).
    """
    file = eval_info_file(path)
    if not file.is_file():
        raise InputError(f"{file}: no such file; expected a lerobot-eval output folder or its eval_info.json")
    try:
        info = json.loads(file.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise InputError(f"{file}: not JSON ({error}); expected lerobot-eval's eval_info.json") from None
    tasks = info.get("per_task") if isinstance(info, dict) else None
    if not isinstance(tasks, list) or not tasks:
        raise InputError(f"{file}: per_task: expected a non-empty list of tasks, got {tasks!r:.80}")
    episodes: list[Episode] = []
    seen: set[tuple[str, int]] = set()
    for position, task in enumerate(tasks):
        suite, task_id, successes = _task_fields(task, f"{file}: per_task[{position}]")
        if (suite, task_id) in seen:
            raise InputError(f"{file}: per_task[{position}]: task {suite} {task_id} is listed twice")
        seen.add((suite, task_id))
        tags = _perturbation(task, suite, f"{file}: per_task[{position}]")
        episodes += [Episode(suite, task_id, index, success, *tags) for index, success in enumerate(successes)]
    _check_aggregates(file, info, episodes)
    return EvalRun(str(path), file, tuple(episodes), _joined_records(file.parent / RECORDS_FOLDER, episodes))


def _joined_records(folder: Path, episodes: list[Episode]) -> tuple[dict, ...]:
    """The record of every episode, checked against eval_info.json's successes; () when there are none.

    Records of episodes past a task's ``n_episodes`` (the rest of lerobot-eval's last batch) are left out.
    """
    file = folder / RECORDS_FILE
    if not file.is_file():
        return ()
    by_episode: dict[tuple, dict] = {}
    for number, record in enumerate(read_records(file), start=1):
        missing = [f for f in RECORD_FIELDS if f not in record] if isinstance(record, dict) else list(RECORD_FIELDS)
        if missing:
            raise InputError(f"{file}, line {number}: expected an episode record with {', '.join(missing)}")
        key = (record["suite"], record["task_id"], record["episode"])
        if key in by_episode:
            raise InputError(f"{file}, line {number}: {key[0]} task {key[1]} episode {key[2]} is recorded twice")
        by_episode[key] = record
    tasks = {(e.suite, e.task_id) for e in episodes}
    stray = sorted({key[:2] for key in by_episode} - tasks)
    if stray:
        raise InputError(f"{file}: records of tasks the eval_info.json does not list: {stray[:5]}")
    joined = []
    for e in episodes:
        record = by_episode.get((e.suite, e.task_id, e.index))
        if record is None:
            raise InputError(
                f"{file}: no record of {e.suite} task {e.task_id} episode {e.index} "
                "(the records are another run's, or were cut short)"
            )
        if record["success"] != e.success:
            raise InputError(
                f"{file}: {e.suite} task {e.task_id} episode {e.index}: the record's success is {record['success']}, "
                f"eval_info.json's is {e.success}; the records belong to another run"
            )
        joined.append(record)
    return tuple(joined)


def _task_fields(task: object, where: str) -> tuple[str, int, list[bool]]:
    if not isinstance(task, dict):
        raise InputError(f"{where}: expected an object with task_group, task_id and metrics, got {task!r:.80}")
    suite, task_id, metrics = task.get("task_group"), task.get("task_id"), task.get("metrics")
    if not isinstance(suite, str) or not suite:
        raise InputError(f"{where}.task_group: expected a suite name, got {suite!r}")
    if not isinstance(task_id, int) or isinstance(task_id, bool) or task_id < 0:
        raise InputError(f"{where}.task_id: expected a non-negative integer, got {task_id!r}")
    successes = metrics.get("successes") if isinstance(metrics, dict) else None
    if not isinstance(successes, list) or not successes:
        raise InputError(f"{where}.metrics.successes: expected a non-empty list of true/false, got {successes!r:.80}")
    if not all(isinstance(s, bool) for s in successes):  # 0/1 or "True" would count, but wrongly typed files lie
        wrong = next(s for s in successes if not isinstance(s, bool))
        raise InputError(f"{where}.metrics.successes: expected true/false per episode, got {wrong!r}")
    return suite, task_id, successes


def _perturbation(task: dict, group: str, where: str) -> tuple[str | None, int | None, str | None]:
    """(axis, level, benchmark): LIBERO-Plus's tag of a merged task, or the offline suite's task group name."""
    perturbation = task.get("perturbation")
    if perturbation is None:
        try:
            cell = parse_task_group(group)
        except ValueError as error:
            raise InputError(f"{where}.task_group: {error}") from None
        return (None, None, None) if cell is None else (cell[1].axis, cell[1].level, OFFLINE_SUITE)
    axis, level = (perturbation.get("axis"), perturbation.get("level")) if isinstance(perturbation, dict) else (0, 0)
    if axis not in AXES or not (level is None or level in range(1, 6)):
        raise InputError(
            f"{where}.perturbation: expected an axis of {AXES} and a level 1-5 or null, got {perturbation!r:.80}"
        )
    return axis, level, LIBERO_PLUS


def _check_aggregates(file: Path, info: dict, episodes: list[Episode]) -> None:
    per_suite = Counter(e.suite for e in episodes)
    groups = info.get("per_group") if isinstance(info.get("per_group"), dict) else {}
    checks = [(f"per_group.{suite}", group, per_suite[suite]) for suite, group in groups.items()]
    for field, aggregate, listed in [*checks, ("overall", info.get("overall"), len(episodes))]:
        count = aggregate.get("n_episodes") if isinstance(aggregate, dict) else None
        if count is not None and count != listed:
            raise InputError(f"{file}: {field}.n_episodes is {count}, but per_task lists {listed} episodes")
