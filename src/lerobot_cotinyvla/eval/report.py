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

Rates and bounds are percent to one decimal, margins percentage points to two, as the paper prints them.
"""

from __future__ import annotations

import csv
import io
import json
import os
import secrets
from collections import Counter
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from pathlib import Path

from lerobot_cotinyvla.eval.report_plots import success_chart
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
LIBERO_SUITES = tuple(load_published_results()["suites"])
REPORT_FILES = ("report.md", "report.csv", "report.json", "success_vs_baselines.png")


@dataclass(frozen=True)
class Episode:
    suite: str
    task_id: int
    index: int  # position in the task's `successes`: the init state with --eval.batch_size=1
    success: bool


@dataclass(frozen=True)
class EvalRun:
    name: str  # the path as given, so two runs from folders with the same name stay apart
    path: Path  # the eval_info.json read
    episodes: tuple[Episode, ...]


def load_run(path: str | Path) -> EvalRun:
    """The episodes of a `lerobot-eval` output folder (or its ``eval_info.json``), checked field by field.

    Every inconsistency is an error rather than a table that looks right: a field missing or of the wrong type, a
    task listed twice (two runs merged by hand), a task without episodes, and ``n_episodes`` aggregates that
    disagree with the episodes listed (a file cut short or edited).
    """
    file = eval_info_file(path)
    if not file.is_file():
        raise ValueError(f"{file}: no such file; expected a lerobot-eval output folder or its eval_info.json")
    try:
        info = json.loads(file.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise ValueError(f"{file}: not JSON ({error}); expected lerobot-eval's eval_info.json") from None
    tasks = info.get("per_task") if isinstance(info, dict) else None
    if not isinstance(tasks, list) or not tasks:
        raise ValueError(f"{file}: per_task: expected a non-empty list of tasks, got {tasks!r:.80}")
    episodes: list[Episode] = []
    seen: set[tuple[str, int]] = set()
    for position, task in enumerate(tasks):
        suite, task_id, successes = _task_fields(task, f"{file}: per_task[{position}]")
        if (suite, task_id) in seen:
            raise ValueError(f"{file}: per_task[{position}]: task {suite} {task_id} is listed twice")
        seen.add((suite, task_id))
        episodes += [Episode(suite, task_id, index, success) for index, success in enumerate(successes)]
    _check_aggregates(file, info, episodes)
    return EvalRun(str(path), file, tuple(episodes))


def eval_info_file(path: str | Path) -> Path:
    return Path(path) / "eval_info.json" if Path(path).is_dir() else Path(path)


def _task_fields(task: object, where: str) -> tuple[str, int, list[bool]]:
    if not isinstance(task, dict):
        raise ValueError(f"{where}: expected an object with task_group, task_id and metrics, got {task!r:.80}")
    suite, task_id, metrics = task.get("task_group"), task.get("task_id"), task.get("metrics")
    if not isinstance(suite, str) or not suite:
        raise ValueError(f"{where}.task_group: expected a suite name, got {suite!r}")
    if not isinstance(task_id, int) or isinstance(task_id, bool) or task_id < 0:
        raise ValueError(f"{where}.task_id: expected a non-negative integer, got {task_id!r}")
    successes = metrics.get("successes") if isinstance(metrics, dict) else None
    if not isinstance(successes, list) or not successes:
        raise ValueError(f"{where}.metrics.successes: expected a non-empty list of true/false, got {successes!r:.80}")
    if not all(isinstance(s, bool) for s in successes):  # 0/1 or "True" would count, but wrongly typed files lie
        wrong = next(s for s in successes if not isinstance(s, bool))
        raise ValueError(f"{where}.metrics.successes: expected true/false per episode, got {wrong!r}")
    return suite, task_id, successes


def _check_aggregates(file: Path, info: dict, episodes: list[Episode]) -> None:
    per_suite = Counter(e.suite for e in episodes)
    groups = info.get("per_group") if isinstance(info.get("per_group"), dict) else {}
    checks = [(f"per_group.{suite}", group, per_suite[suite]) for suite, group in groups.items()]
    for field, aggregate, listed in [*checks, ("overall", info.get("overall"), len(episodes))]:
        count = aggregate.get("n_episodes") if isinstance(aggregate, dict) else None
        if count is not None and count != listed:
            raise ValueError(f"{file}: {field}.n_episodes is {count}, but per_task lists {listed} episodes")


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
        raise ValueError(f"--baselines: unknown {', '.join(map(repr, unknown))}; the LIBERO table has: {known}")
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
            raise ValueError(
                f"--paired: {len(only)} episodes are only in {run.name} (first: {listed}); "
                "a paired test needs both runs on the same episodes"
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


def build_report(
    run_paths: list[str], *, paired: tuple[str, str] | None = None, baselines: list[str] | None = None
) -> Report:
    """Every run loaded and checked, and every number computed, before anything is written."""
    runs = [load_run(path) for path in run_paths]
    by_file = {run.path.resolve(): run for run in runs}
    if len(by_file) < len(runs):
        raise ValueError("RUN: the same eval_info.json is given twice")
    comparison = None
    if paired:
        pair = [by_file.get(eval_info_file(path).resolve()) for path in paired]
        if None in pair:
            missing = paired[pair.index(None)]
            raise ValueError(f"--paired: {missing} is not one of the RUNs ({', '.join(r.name for r in runs)})")
        comparison = paired_comparison(*pair)
    chosen = libero_baselines(baselines)
    rows = [row for run in runs for row in success_rows(run)]
    return Report(runs, rows, chosen, margins(rows, chosen), comparison)


def write_report(report: Report, out: str | Path) -> list[Path]:
    """The four REPORT_FILES in ``out``, each replaced atomically; nothing else there is touched."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    contents = [
        report_markdown(report).encode(),
        report_csv(report).encode(),
        (json.dumps(report_json(report), indent=2) + "\n").encode(),
        success_chart(report.rows, report.baselines),
    ]
    paths = [out / name for name in REPORT_FILES]
    for path, content in zip(paths, contents, strict=True):
        _replace_atomically(path, content)
    return paths


def _replace_atomically(path: Path, content: bytes) -> None:
    """Written beside ``path`` and renamed over it, so a reader sees the old file or the new one, never half."""
    staging = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
    try:
        with open(staging, "xb") as file:
            file.write(content)
            file.flush()
            os.fsync(file.fileno())
        os.replace(staging, path)
    finally:
        staging.unlink(missing_ok=True)


def report_csv(report: Report) -> str:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(SuccessRow.__dataclass_fields__), lineterminator="\n")
    writer.writeheader()
    writer.writerows(asdict(row) for row in report.rows)
    return buffer.getvalue()


def report_json(report: Report) -> dict:
    return {
        "confidence": 0.95,
        "baseline_episodes_per_suite": BASELINE_EPISODES_PER_SUITE,
        "runs": [{"name": r.name, "eval_info": str(r.path), "episodes": len(r.episodes)} for r in report.runs],
        "success": [asdict(row) for row in report.rows],
        "baselines": [asdict(b) for b in report.baselines],
        "margins": [asdict(m) for m in report.margins],
        "paired": asdict(report.paired) if report.paired else None,
    }


def report_markdown(report: Report) -> str:
    lines = ["# Success report", "", "## Success per suite", ""]
    lines += _table(
        ["run", "suite", "successes", "success %", "Wilson 95%"],
        [
            [r.run, r.suite, f"{r.successes}/{r.episodes}", f"{r.rate:.1f}", _interval(r)]
            for r in report.rows
            if r.task_id == ALL
        ],
    )
    lines += ["", "## Success per task", ""]
    lines += _table(
        ["run", "suite", "task", "successes", "success %", "Wilson 95%"],
        [
            [r.run, r.suite, str(r.task_id), f"{r.successes}/{r.episodes}", f"{r.rate:.1f}", _interval(r)]
            for r in report.rows
            if r.task_id != ALL
        ],
    )
    if report.margins:
        lines += [
            "",
            "## Margins over the paper's standard LIBERO table",
            "",
            "Run minus the printed rate, in percentage points, with the unpooled normal 95% interval. The baselines "
            f"publish percentages only: each is taken as that rate of {BASELINE_EPISODES_PER_SUITE} episodes, the "
            f"standard protocol ({STANDARD_TRIALS_PER_TASK} trials x {STANDARD_TASKS_PER_SUITE} tasks per suite).",
        ]
        partial = sorted({(m.run, m.suite, m.tasks) for m in report.margins if m.tasks < STANDARD_TASKS_PER_SUITE})
        if partial:
            lines.append("")
        for run, suite, tasks in partial:
            lines.append(f"- {run} covers {tasks} of the {STANDARD_TASKS_PER_SUITE} tasks of {suite}.")
        for run in report.runs:
            mine = [m for m in report.margins if m.run == run.name]
            if not mine:  # no LIBERO suite in this run
                continue
            suites = list(dict.fromkeys(m.suite for m in mine))
            cells = {
                (m.baseline, m.suite): f"{m.baseline_rate:.1f}: {m.margin:+.2f} [{m.low:+.2f}, {m.high:+.2f}]"
                for m in mine
            }
            lines += ["", f"### {run.name}", ""] + _table(
                ["baseline", *(f"{s} (baseline %: margin [95%])" for s in suites)],
                [
                    [b.name, *(cells.get((b.name, s), "n/a") for s in suites)]
                    for b in report.baselines
                    if any((b.name, s) in cells for s in suites)
                ],
            )
    if report.paired:
        p = report.paired
        lines += ["", "## Paired comparison (exact McNemar)", ""] + _table(
            ["reference", "intervention", "episodes", "reference successes", "intervention successes", "b", "c", "p"],
            [
                [p.reference, p.intervention]
                + [str(n) for n in (p.episodes, p.reference_successes, p.intervention_successes, p.b, p.c)]
                + [f"{p.p_value:.4g}"]
            ],
        )
        lines += ["", "b: episodes the reference solved and the intervention failed; c: the reverse."]
    return "\n".join(lines) + "\n"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + ["| " + " | ".join(r) + " |" for r in rows]


def _interval(row: SuccessRow) -> str:
    return f"[{row.wilson_low:.1f}, {row.wilson_high:.1f}]"


def _percents(*fractions: float, places: int = 1) -> tuple[float, ...]:
    return tuple(round(100 * f, places) for f in fractions)
