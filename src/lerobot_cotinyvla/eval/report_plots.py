"""The chart of `cotinyvla report`: each run's success per suite among the paper's LIBERO baselines.

Drawn with matplotlib's object API on the Agg canvas rather than `pyplot`, so that making a report neither needs
a display nor changes the backend of a program that imports this.
"""

from __future__ import annotations

import io
from typing import TYPE_CHECKING, NamedTuple

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

if TYPE_CHECKING:  # report imports this module; the types are only for reading
    from lerobot_cotinyvla.eval.report import Baseline, SuccessRow

RUN_COLOURS = ("tab:red", "tab:blue", "tab:green", "tab:orange", "tab:purple", "tab:brown", "tab:pink", "tab:olive")
BASELINE_COLOUR = "lightgray"


class Bar(NamedTuple):
    label: str
    rate: float  # percent
    error: tuple[float, float] | None  # below and above the rate; a run's Wilson interval
    colour: str


def success_chart(rows: list[SuccessRow], baselines: list[Baseline]) -> bytes:
    """PNG: one panel per suite the runs cover, a horizontal bar per run and per baseline with a number there,
    highest first. Runs carry their Wilson 95% interval; the baselines' printed rates carry none, as they
    publish no episode counts."""
    suite_rows = [r for r in rows if r.suite != "all" and r.task_id == "all"]
    suites = list(dict.fromkeys(r.suite for r in suite_rows))
    colours = {run: RUN_COLOURS[i % len(RUN_COLOURS)] for i, run in enumerate(dict.fromkeys(r.run for r in rows))}
    panels = []
    for suite in suites:
        bars = [
            Bar(r.run, r.rate, (r.rate - r.wilson_low, r.wilson_high - r.rate), colours[r.run])
            for r in suite_rows
            if r.suite == suite
        ]
        bars += [
            Bar(b.name, b.success_rate[suite], None, BASELINE_COLOUR)
            for b in baselines
            if b.success_rate.get(suite) is not None
        ]
        panels.append((suite, sorted(bars, key=lambda bar: bar.rate)))  # barh draws bottom-up: highest on top
    tallest = max(len(bars) for _, bars in panels)
    figure = Figure(figsize=(4.5 * len(panels) + 2, 1.2 + 0.24 * tallest), layout="constrained")
    FigureCanvasAgg(figure)
    for axes, (suite, bars) in zip(figure.subplots(1, len(panels), squeeze=False)[0], panels, strict=True):
        positions = range(len(bars))
        axes.barh(positions, [bar.rate for bar in bars], color=[bar.colour for bar in bars])
        for position, bar in zip(positions, bars, strict=True):
            if bar.error is not None:
                below, above = bar.error
                axes.errorbar(bar.rate, position, xerr=[[below], [above]], fmt="none", ecolor="black", capsize=3)
        axes.set_yticks(list(positions), [bar.label for bar in bars], fontsize=7)
        axes.set_xlim(0, 100)
        axes.set_xlabel("success %")
        axes.set_title(suite)
        axes.grid(axis="x", alpha=0.3)
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=120)
    return buffer.getvalue()
