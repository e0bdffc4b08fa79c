"""`cotinyvla report`: success tables with intervals, margins over the paper's LIBERO table, and paired tests.

Three views of a run's episodes (`runs.py` reads them from `lerobot-eval`'s output):

- success per task, per suite and over all suites, each with its Wilson 95% interval (``wilson_interval``);
- margins over the methods of the paper's standard LIBERO table (``tab:standard``): the run's rate minus the
  printed rate, with the unpooled independent-normal interval (``difference_interval``). The baselines publish
  percentages only, so their count is the printed rate times 500 episodes, the standard protocol of 50 trials on
  each of a suite's 10 tasks; a run that covers fewer tasks is compared on those tasks alone;
- the exact McNemar test of two runs on the same episodes (``mcnemar_exact``), e.g. a test-time intervention
  against its reference.

A run with per-episode records adds the reasoning-consistency figures (`reasoning_consistency.py`) and the init
state of every episode, which a paired test then checks; a perturbed run adds the tables per axis and level
(`axes.py`), and runs placed at their input configuration's forward time the speed points (`speed.py`).

Rates and bounds are percent to one decimal, margins percentage points to two, as the paper prints them.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from lerobot_cotinyvla.envs.libero import LIBERO_SUITES
from lerobot_cotinyvla.errors import InputError
from lerobot_cotinyvla.eval.run_folder import eval_info_file
from lerobot_cotinyvla.report.axes import AxisRow, PlusMargin, axis_rows, plus_baselines, plus_margins
from lerobot_cotinyvla.report.reasoning_consistency import ReasoningConsistency, reasoning_consistency
from lerobot_cotinyvla.report.runs import Episode, EvalRun, load_run
from lerobot_cotinyvla.report.speed import SpeedPoint, read_forward_profile, speed_points
from lerobot_cotinyvla.report.statistics import (
    difference_interval,
    load_published_results,
    mcnemar_exact,
    wilson_interval,
)

STANDARD_TRIALS_PER_TASK = 50
STANDARD_TASKS_PER_SUITE = 10
BASELINE_EPISODES_PER_SUITE = STANDARD_TRIALS_PER_TASK * STANDARD_TASKS_PER_SUITE
ALL = "all"  # the suite or task_id of a row that pools a suite's tasks, or a run's suites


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
        # A LIBERO scene is its init state and its seed (the seed places the jointless fixtures).
        scenes = [
            {(r["suite"], r["task_id"], r["episode"]): (r["init_state"], r["seed"]) for r in run.records}
            for run in (reference, intervention)
        ]
        differing = sorted(k for k in scenes[0] if scenes[0][k] != scenes[1][k])
        if differing:
            s, t, i = differing[0]
            (state_a, seed_a), (state_b, seed_b) = scenes[0][differing[0]], scenes[1][differing[0]]
            raise InputError(
                f"--paired: {len(differing)} episodes start from different scenes in the two runs (first: {s} task "
                f"{t} episode {i}: init state {state_a} seed {seed_a} vs init state {state_b} seed {seed_b})"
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
