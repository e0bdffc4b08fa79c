"""`cotinyvla report`: success tables with intervals, margins over the paper's LIBERO table, and paired tests.

Three views of a run's episodes (`runs.py` reads them from `lerobot-eval`'s output):

- success per task, per suite and over all suites, each with its Wilson 95% interval (``wilson_interval``);
- margins over the methods of the paper's standard LIBERO table (``tab:standard``): the run's rate minus the
  printed rate, with Newcombe's hybrid score interval (``difference_interval``). The baselines publish
  percentages only, so their count is the printed rate times the table protocol's episodes per suite
  (``StandardProtocol``). A suite the run did not evaluate by that protocol gets no margins, only the reason: a
  rate over other tasks, fewer trials or other init states is not the quantity the table prints, and an interval
  would dress the difference up as a comparison;
- the exact McNemar test of two runs on the same episodes (``mcnemar_exact``), e.g. a test-time intervention
  against its reference.

A run with per-episode records adds the reasoning-consistency figures (`reasoning_consistency.py`) and the init
state of every episode, which a paired test then checks; a perturbed run adds the tables per axis and level
(`axes.py`), and runs placed at their input configuration's forward time the speed points (`speed.py`).

Rates and bounds are percent to one decimal, margins percentage points to two, as the paper prints them.
"""

from __future__ import annotations

from collections import Counter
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
class StandardProtocol:
    """How the paper's standard LIBERO table was run (``published_results.json``'s ``libero``): every task of a
    suite, ``trials_per_task`` episodes each, episode k of a task from the task's init state k."""

    tasks_per_suite: int
    trials_per_task: int

    @property
    def episodes_per_suite(self) -> int:
        return self.tasks_per_suite * self.trials_per_task

    def deviation(self, run: EvalRun, suite: str) -> str | None:
        """Each condition the run's episodes of ``suite`` fail, with its numbers; None when they follow the protocol.

        The init states are checked against the run's episode records. Without records, episode k (the k-th entry
        of a task's successes) is taken to start from init state k: lerobot-eval's LIBERO envs start it so unless
        run with ``--env.init_states=false``, which its eval_info.json does not record.
        """
        episodes = [e for e in run.episodes if e.suite == suite]
        trials = Counter(e.task_id for e in episodes)
        reasons = []
        if set(trials) != set(range(self.tasks_per_suite)):
            covered = len(set(trials) & set(range(self.tasks_per_suite)))
            reasons.append(f"{covered} of its {self.tasks_per_suite} tasks")
        fewest, most = min(trials.values()), max(trials.values())
        if not fewest == most == self.trials_per_task:
            spread = str(fewest) if fewest == most else f"{fewest} to {most}"
            reasons.append(f"{spread} trials per task, not {self.trials_per_task}")
        records = [r for r in run.records if r["suite"] == suite]
        elsewhere = [r for r in records if _start(r) != (r["task_id"], r["episode"])]
        if elsewhere:
            first = elsewhere[0]
            task, state = _start(first)
            reasons.append(
                f"{len(elsewhere)} of {len(records)} episodes not from their task's init state k (first: task "
                f"{first['task_id']} episode {first['episode']} from task {task}'s init state {state})"
            )
        return "; ".join(reasons) or None


def _start(record: dict) -> tuple[int, int]:
    """(task, init state) an episode started from: a record without ``init_state_task_id`` started from its own
    task's, as do stock LIBERO's; ``init_state`` is -1 where the env ran without init states."""
    task = record.get("init_state_task_id")
    return (record["task_id"] if task is None else task), record["init_state"]


def standard_protocol() -> StandardProtocol:
    table = load_published_results()["libero"]
    return StandardProtocol(table["tasks_per_suite"], table["trials_per_task"])


@dataclass(frozen=True)
class Margin:
    run: str
    suite: str
    baseline: str
    baseline_rate: float  # printed percent
    margin: float  # run minus baseline, percentage points
    low: float
    high: float


@dataclass(frozen=True)
class NoMargins:
    """A suite of a run that the table has numbers for but that does not follow its protocol."""

    run: str
    suite: str
    reason: str  # StandardProtocol.deviation


def margins(
    runs: list[EvalRun], rows: list[SuccessRow], baselines: list[Baseline], protocol: StandardProtocol
) -> tuple[list[Margin], list[NoMargins]]:
    """Run minus baseline for every suite of a run that a baseline has a number for and that follows the protocol;
    the run's count against the protocol's episodes per suite x the printed rate, as the paper's margins take the
    baselines' percentages. Every other such suite gets its reason instead."""
    result, refused = [], []
    n = protocol.episodes_per_suite
    for run in runs:
        for row in (r for r in rows if r.run == run.name and r.suite != ALL and r.task_id == ALL):
            rates = [(b, b.success_rate.get(row.suite)) for b in baselines]
            rates = [(b, rate) for b, rate in rates if rate is not None]
            if not rates:
                continue
            reason = protocol.deviation(run, row.suite)
            if reason:
                refused.append(NoMargins(run.name, row.suite, reason))
                continue
            for baseline, rate in rates:
                diff, low, high = difference_interval(row.successes, row.episodes, rate / 100 * n, n)
                result.append(Margin(run.name, row.suite, baseline.name, rate, *_percents(diff, low, high, places=2)))
    return result, refused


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
    protocol: StandardProtocol
    margins: list[Margin]
    no_margins: list[NoMargins]  # suites a baseline has a number for, run by another protocol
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
    protocol = standard_protocol()
    standard, refused = margins([run for run in runs if run.name not in plus_runs], rows, chosen, protocol)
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
        protocol,
        standard,
        refused,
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
