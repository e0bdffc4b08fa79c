"""`cotinyvla report`: success tables with intervals, margins over the paper's LIBERO table, and paired tests.

The input is what `lerobot-eval` writes for any policy, ``eval_info.json``: its ``per_task`` list keeps every
episode's success, so everything here is recomputed from episodes and never from the aggregates ``pc_success``
(which carry no interval and cannot be paired). Episode k of a task is the k-th entry of its ``successes``, with
``--eval.batch_size=1`` the episode from init state k: that is what a paired comparison matches on.

Three views of the same episodes:

- success per task, per suite and over all suites, each with its Wilson 95% interval (``wilson_interval``);
- margins over the methods of the paper's standard LIBERO table (``tab:standard``): the run's rate minus the
  printed rate, with the unpooled independent-normal interval (``difference_interval``). The baselines publish
  percentages only, so their count is the printed rate times 500 episodes, the standard protocol of 50 trials on
  each of a suite's 10 tasks; a run that covers fewer tasks is compared on those tasks alone;
- the exact McNemar test of two runs on the same episodes (``mcnemar_exact``), e.g. a test-time intervention
  against its reference.

A run evaluated with ``--env.type=cotinyvla_libero --env.records_dir=OUTPUT_DIR/records`` also has per-episode
records (``eval/episode_records.py``) beside its ``eval_info.json``. They are joined to its episodes exactly (every
episode has one record, with the same success) and add the reasoning-consistency figures
(``eval/reasoning_consistency.py``) and the init state of every episode, which a paired test then checks.

Rates and bounds are percent to one decimal, margins percentage points to two, as the paper prints them.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from lerobot_cotinyvla.envs.libero import LIBERO_SUITES
from lerobot_cotinyvla.envs.perturbations import parse_task_group
from lerobot_cotinyvla.errors import InputError
from lerobot_cotinyvla.eval.episode_records import RECORDS_FILE, read_records
from lerobot_cotinyvla.eval.reasoning_consistency import ReasoningConsistency, reasoning_consistency
from lerobot_cotinyvla.eval.report_axes import (
    AXES,
    LIBERO_PLUS,
    OFFLINE_SUITE,
    AxisRow,
    PlusMargin,
    axis_rows,
    plus_baselines,
    plus_margins,
)
from lerobot_cotinyvla.eval.report_speed import SpeedPoint, read_forward_profile, speed_points
from lerobot_cotinyvla.eval.run_folder import RECORDS_FOLDER, eval_info_file
from lerobot_cotinyvla.eval.statistics import (
    difference_interval,
    load_published_results,
    mcnemar_exact,
    wilson_interval,
)

STANDARD_TRIALS_PER_TASK = 50
STANDARD_TASKS_PER_SUITE = 10
BASELINE_EPISODES_PER_SUITE = STANDARD_TRIALS_PER_TASK * STANDARD_TASKS_PER_SUITE
ALL = "all"  # the suite or task_id of a row that pools a suite's tasks, or a run's suites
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


def _suites(episodes: Iterable[Episode]) -> list[str]:
    """The suites present, LIBERO's in the paper's order (Spatial, Object, Goal, Long), then any others."""
    present = {e.suite for e in episodes}
    return [s for s in LIBERO_SUITES if s in present] + sorted(present - set(LIBERO_SUITES))


@dataclass(frozen=True)
class SuccessRow:
    run: str
    suite: str  # or ALL
    task_id: int | str  # or ALL
    successes: int
    episodes: int
    rate: float  # percent
    wilson_low: float
    wilson_high: float


def success_row(run: str, suite: str, task_id: int | str, episodes: list[Episode]) -> SuccessRow:
    successes = sum(e.success for e in episodes)
    rate = successes / len(episodes)
    return SuccessRow(
        run, suite, task_id, successes, len(episodes), *_percents(rate, *wilson_interval(successes, len(episodes)))
    )


def success_rows(run: EvalRun) -> list[SuccessRow]:
    """Per suite: one row per task, then the suite's pooled row; last, the run's row over all its episodes."""
    rows = []
    for suite in _suites(run.episodes):
        in_suite = [e for e in run.episodes if e.suite == suite]
        for task_id in sorted({e.task_id for e in in_suite}):
            rows.append(success_row(run.name, suite, task_id, [e for e in in_suite if e.task_id == task_id]))
        rows.append(success_row(run.name, suite, ALL, in_suite))
    return [*rows, success_row(run.name, ALL, ALL, list(run.episodes))]


@dataclass(frozen=True)
class Baseline:
    name: str  # the table's name, with its size where the table lists a name twice (SmolVLA at three sizes)
    success_rate: dict[str, float | None]  # printed percent per suite; None where the paper has no number


def libero_baselines(names: list[str] | None = None) -> list[Baseline]:
    """Methods of the paper's standard LIBERO table, all of them or those named (a bare name picks every size).

    The paper's own CoTinyVLA row is one of them, so that a reproduction reads its gap to the printed number.
    """
    methods = load_published_results()["libero"]["methods"]
    plain = [m["name"] for m in methods]
    table = [
        Baseline(m["name"] if plain.count(m["name"]) == 1 else f"{m['name']} ({m['params']})", m["success_rate"])
        for m in methods
    ]
    if names is None:
        return table
    unknown = [n for n in names if n not in plain and n not in {b.name for b in table}]
    if unknown:
        known = ", ".join(dict.fromkeys([*plain, *(b.name for b in table)]))
        raise InputError(f"--baselines: unknown {', '.join(map(repr, unknown))}; the LIBERO table has: {known}")
    return [b for b, plain_name in zip(table, plain, strict=True) if b.name in names or plain_name in names]


@dataclass(frozen=True)
class Margin:
    run: str
    suite: str
    tasks: int  # tasks of the suite the run covers; the baseline's rate is over all STANDARD_TASKS_PER_SUITE
    baseline: str
    baseline_rate: float  # printed percent
    margin: float  # run minus baseline, percentage points
    low: float
    high: float


def margins(rows: list[SuccessRow], baselines: list[Baseline]) -> list[Margin]:
    """Run minus baseline for every suite row that a baseline has a number for; the run's count against
    BASELINE_EPISODES_PER_SUITE x the printed rate, as the paper's margins take the baselines' percentages."""
    result = []
    for row in (r for r in rows if r.suite != ALL and r.task_id == ALL):
        tasks = sum(r.run == row.run and r.suite == row.suite and r.task_id != ALL for r in rows)
        for baseline in baselines:
            rate = baseline.success_rate.get(row.suite)
            if rate is None:
                continue
            n = BASELINE_EPISODES_PER_SUITE
            diff, low, high = difference_interval(row.successes, row.episodes, rate / 100 * n, n)
            result.append(Margin(row.run, row.suite, tasks, baseline.name, rate, *_percents(diff, low, high, places=2)))
    return result


@dataclass(frozen=True)
class PairedComparison:
    reference: str
    intervention: str
    episodes: int
    reference_successes: int
    intervention_successes: int
    b: int  # episodes the reference solved and the intervention failed
    c: int  # the reverse
    p_value: float  # exact two-sided McNemar


def paired_comparison(reference: EvalRun, intervention: EvalRun) -> PairedComparison:
    """Both runs on the same episodes, matched on (suite, task_id, episode index); any episode in one run only is
    an error, since dropping it would test a different set of episodes than either run's table shows."""
    ref = {(e.suite, e.task_id, e.index): e.success for e in reference.episodes}
    other = {(e.suite, e.task_id, e.index): e.success for e in intervention.episodes}
    for run, only in ((reference, ref.keys() - other.keys()), (intervention, other.keys() - ref.keys())):
        if only:
            listed = ", ".join(f"{s} task {t} episode {i}" for s, t, i in sorted(only)[:5])
            raise InputError(
                f"--paired: {len(only)} episodes are only in {run.name} (first: {listed}); "
                "a paired test needs both runs on the same episodes"
            )
    if reference.records and intervention.records:
        init_states = [
            {(r["suite"], r["task_id"], r["episode"]): r["init_state"] for r in run.records}
            for run in (reference, intervention)
        ]
        differing = sorted(k for k in init_states[0] if init_states[0][k] != init_states[1][k])
        if differing:
            s, t, i = differing[0]
            raise InputError(
                f"--paired: {len(differing)} episodes start from different init states in the two runs "
                f"(first: {s} task {t} episode {i}: {init_states[0][differing[0]]} vs {init_states[1][differing[0]]})"
            )
    b = sum(ref[k] and not other[k] for k in ref)
    c = sum(other[k] and not ref[k] for k in ref)
    return PairedComparison(
        reference.name, intervention.name, len(ref), sum(ref.values()), sum(other.values()), b, c, mcnemar_exact(b, c)
    )


@dataclass(frozen=True)
class Report:
    runs: list[EvalRun]
    rows: list[SuccessRow]
    baselines: list[Baseline]
    margins: list[Margin]
    paired: PairedComparison | None
    consistency: list[ReasoningConsistency]
    axes: list[AxisRow]  # LIBERO-Plus and offline-suite runs only
    plus_margins: list[PlusMargin]
    speed: list[SpeedPoint]  # runs placed at their input configuration's forward time


def build_report(
    run_paths: list[str],
    *,
    paired: tuple[str, str] | None = None,
    baselines: list[str] | None = None,
    forward_profile: str | None = None,
    input_configs: dict[str, str] | None = None,
) -> Report:
    """Every run loaded and checked, and every number computed, before anything is written."""
    runs = [load_run(path) for path in run_paths]
    by_file = {run.path.resolve(): run for run in runs}
    if len(by_file) < len(runs):
        raise InputError("RUN: the same eval_info.json is given twice")
    comparison = None
    if paired:
        pair = [by_file.get(eval_info_file(path).resolve()) for path in paired]
        if None in pair:
            missing = paired[pair.index(None)]
            raise InputError(f"--paired: {missing} is not one of the RUNs ({', '.join(r.name for r in runs)})")
        comparison = paired_comparison(*pair)
    chosen = libero_baselines(baselines)
    rows = [row for run in runs for row in success_rows(run)]
    axes = [row for run in runs for row in axis_rows(run)]
    # A perturbed run is compared with the LIBERO-Plus tables (LIBERO-Plus runs only), not with standard LIBERO's.
    plus_runs = {row.run for row in axes}
    standard = margins([r for r in rows if r.run not in plus_runs], chosen)
    speed = []
    if forward_profile or input_configs:
        if not (forward_profile and input_configs):
            raise InputError("--forward-profile and --input-config go together: the profile and each run's input")
        overall = {r.run: r for r in rows if r.suite == ALL}
        speed = speed_points(overall, read_forward_profile(forward_profile), input_configs)
    return Report(
        runs,
        rows,
        chosen,
        standard,
        comparison,
        consistency_rows(runs),
        axes,
        plus_margins(axes, plus_baselines()),
        speed,
    )


def consistency_rows(runs: list[EvalRun]) -> list[ReasoningConsistency]:
    """Per run with records: one row per suite, then one over the run's suites."""
    rows = []
    for run in runs:
        suites = _suites(run.episodes) if run.records else []
        groups = [(suite, [r for r in run.records if r["suite"] == suite]) for suite in suites]
        if groups:
            groups.append((ALL, list(run.records)))
        for suite, records in groups:
            row = reasoning_consistency(run.name, suite, records)
            if row is not None:
                rows.append(row)
    return rows


def _percents(*fractions: float, places: int = 1) -> tuple[float, ...]:
    return tuple(round(100 * f, places) for f in fractions)
