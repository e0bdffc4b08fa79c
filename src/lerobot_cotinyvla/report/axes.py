"""Perturbed runs in `cotinyvla report`: success per perturbation axis and difficulty level, margins over the paper's
LIBERO-Plus tables.

A run carries axes when its `eval_info.json` was merged from LIBERO-Plus shards (`envs/libero_plus.py` tags every
task with its axis and level), or when it ran the offline robustness suite (`envs/robustness_suite.py`: one task
group per axis and level, and the stock task as level 0). A LIBERO-Plus run's suite totals are compared with the
published LIBERO-Plus methods, whose success counts the paper reconstructs (Table ``tab:wilson``), each margin
with Newcombe's hybrid score interval (``difference_interval``, within 0.01 points of the paper's ``tab:margins``
at these counts); per-axis rates are printed beside the baselines' without an interval, as the baselines publish
percentages only. The offline suite's rows have no baselines: its numbers are not LIBERO-Plus numbers.
"""

from __future__ import annotations

from dataclasses import dataclass

from lerobot_cotinyvla.envs.libero_plus import AXES
from lerobot_cotinyvla.envs.perturbations import STOCK
from lerobot_cotinyvla.report.runs import LIBERO_PLUS, OFFLINE_SUITE, Episode, EvalRun
from lerobot_cotinyvla.report.statistics import difference_interval, load_published_results, wilson_interval

TOTAL = "total"


@dataclass(frozen=True)
class AxisRow:
    benchmark: str  # LIBERO_PLUS or OFFLINE_SUITE
    run: str
    suite: str
    axis: str  # one of AXES, TOTAL (every perturbed episode), or STOCK (the offline suite's level 0)
    level: int | None  # None: every level of the axis
    successes: int
    episodes: int
    rate: float  # percent
    wilson_low: float
    wilson_high: float


@dataclass(frozen=True)
class PlusBaseline:
    name: str
    suites: dict[str, dict]  # per suite: success_rate, axes (percent per axis), successes, episodes


@dataclass(frozen=True)
class PlusMargin:
    run: str
    suite: str
    baseline: str
    baseline_rate: float
    margin: float  # percentage points
    low: float
    high: float


def plus_baselines() -> list[PlusBaseline]:
    """The methods of the paper's four LIBERO-Plus tables, CoTinyVLA's own row included."""
    return [PlusBaseline(m["name"], m["suites"]) for m in load_published_results()["libero_plus"]["methods"]]


def axis_rows(run: EvalRun) -> list[AxisRow]:
    """Per benchmark and suite: the stock task (offline suite), each axis over its levels, then per level, then the
    total over the perturbed episodes; () for untagged runs."""
    rows = []
    for benchmark in (LIBERO_PLUS, OFFLINE_SUITE):
        tagged = [e for e in run.episodes if e.benchmark == benchmark]
        by_suite: dict[str, list[Episode]] = {}
        for e in tagged:  # an offline task group is "<suite>@<axis>-<level>"
            by_suite.setdefault(e.suite.split("@")[0], []).append(e)
        for suite, in_suite in by_suite.items():
            stock = [e for e in in_suite if e.axis == STOCK]
            if stock:
                rows.append(_row(benchmark, run.name, suite, STOCK, 0, stock))
            perturbed = [e for e in in_suite if e.axis != STOCK]
            for axis in AXES:
                on_axis = [e for e in perturbed if e.axis == axis]
                if not on_axis:
                    continue
                rows.append(_row(benchmark, run.name, suite, axis, None, on_axis))
                for level in sorted({e.level for e in on_axis if e.level is not None}):
                    rows.append(_row(benchmark, run.name, suite, axis, level, [e for e in on_axis if e.level == level]))
            if perturbed:
                rows.append(_row(benchmark, run.name, suite, TOTAL, None, perturbed))
    return rows


def _row(benchmark: str, run: str, suite: str, axis: str, level: int | None, episodes: list[Episode]) -> AxisRow:
    successes = sum(e.success for e in episodes)
    low, high = wilson_interval(successes, len(episodes))
    return AxisRow(
        benchmark,
        run,
        suite,
        axis,
        level,
        successes,
        len(episodes),
        *(round(100 * v, 1) for v in (successes / len(episodes), low, high)),
    )


def plus_margins(rows: list[AxisRow], baselines: list[PlusBaseline]) -> list[PlusMargin]:
    """Each LIBERO-Plus run's suite total minus each baseline's, with Newcombe's hybrid score 95% interval on the
    counts (the offline suite's totals are not LIBERO-Plus numbers and get no margin)."""
    margins = []
    for row in (r for r in rows if r.axis == TOTAL and r.benchmark == LIBERO_PLUS):
        for baseline in baselines:
            published = baseline.suites.get(row.suite)
            if published is None:
                continue
            diff, low, high = difference_interval(
                row.successes, row.episodes, published["successes"], published["episodes"]
            )
            margins.append(
                PlusMargin(
                    row.run,
                    row.suite,
                    baseline.name,
                    published["success_rate"],
                    *(round(100 * v, 2) for v in (diff, low, high)),
                )
            )
    return margins
