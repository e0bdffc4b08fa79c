"""LIBERO-Plus in `cotinyvla report`: success per perturbation axis and difficulty level, margins over the paper's
LIBERO-Plus tables.

A run carries axes when its `eval_info.json` was merged from LIBERO-Plus shards (`libero_plus.merge_shards` tags
every task with its axis and level). Its suite totals are compared with the published LIBERO-Plus methods, whose
success counts the paper reconstructs (Table ``tab:wilson``), so each margin has the same unpooled interval as the
paper's ``tab:margins``; per-axis rates are printed beside the baselines' without an interval, as the baselines
publish percentages only.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from lerobot_cotinyvla.eval.statistics import difference_interval, load_published_results, wilson_interval

if TYPE_CHECKING:  # report imports this module; the types are only for reading
    from lerobot_cotinyvla.eval.report import Episode, EvalRun

AXES = tuple(load_published_results()["libero_plus"]["axes"])  # the paper's column order
TOTAL = "total"


@dataclass(frozen=True)
class AxisRow:
    run: str
    suite: str
    axis: str  # one of AXES, or TOTAL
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
    """Per suite: each axis over its levels, then per level, then the suite's total; () for untagged runs."""
    tagged = [e for e in run.episodes if e.axis is not None]
    rows = []
    for suite in dict.fromkeys(e.suite for e in tagged):
        in_suite = [e for e in tagged if e.suite == suite]
        for axis in AXES:
            on_axis = [e for e in in_suite if e.axis == axis]
            if not on_axis:
                continue
            rows.append(_row(run.name, suite, axis, None, on_axis))
            for level in sorted({e.level for e in on_axis if e.level is not None}):
                rows.append(_row(run.name, suite, axis, level, [e for e in on_axis if e.level == level]))
        rows.append(_row(run.name, suite, TOTAL, None, in_suite))
    return rows


def _row(run: str, suite: str, axis: str, level: int | None, episodes: list[Episode]) -> AxisRow:
    successes = sum(e.success for e in episodes)
    low, high = wilson_interval(successes, len(episodes))
    return AxisRow(
        run,
        suite,
        axis,
        level,
        successes,
        len(episodes),
        *(round(100 * v, 1) for v in (successes / len(episodes), low, high)),
    )


def plus_margins(rows: list[AxisRow], baselines: list[PlusBaseline]) -> list[PlusMargin]:
    """Each run's suite total minus each baseline's, with the unpooled normal 95% interval on the counts."""
    margins = []
    for row in (r for r in rows if r.axis == TOTAL):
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
