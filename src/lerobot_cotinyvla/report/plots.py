"""The charts of `cotinyvla report`: each run's success per suite among the paper's LIBERO baselines and, for
LIBERO-Plus runs, a radar over the seven axes and success against difficulty level.

Drawn with matplotlib's object API on the Agg canvas rather than `pyplot`, so that making a report neither needs
a display nor changes the backend of a program that imports this.
"""

from __future__ import annotations

import io
import math
from typing import NamedTuple

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from lerobot_cotinyvla.envs.libero_plus import AXES
from lerobot_cotinyvla.envs.perturbations import STOCK
from lerobot_cotinyvla.report.axes import AxisRow, PlusBaseline
from lerobot_cotinyvla.report.report import Baseline, SuccessRow
from lerobot_cotinyvla.report.runs import OFFLINE_SUITE
from lerobot_cotinyvla.report.speed import SpeedPoint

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
    return _png(figure)


def _png(figure: Figure) -> bytes:
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=120)
    return buffer.getvalue()


def axis_radar(rows: list[AxisRow], baselines: list[PlusBaseline]) -> bytes:
    """PNG: per suite, a radar of success % over the seven axes: each run, the paper's CoTinyVLA row and the
    strongest other baseline of the suite (highest total)."""
    suites = list(dict.fromkeys(r.suite for r in rows))
    angles = [2 * math.pi * i / len(AXES) for i in range(len(AXES))] + [0.0]
    figure = Figure(figsize=(4.2 * len(suites), 4.4), layout="constrained")
    FigureCanvasAgg(figure)
    for index, suite in enumerate(suites, start=1):
        axes = figure.add_subplot(1, len(suites), index, projection="polar")
        lines = []
        for run in dict.fromkeys(r.run for r in rows if r.suite == suite):
            rates = {r.axis: r.rate for r in rows if r.run == run and r.suite == suite and r.level is None}
            lines.append((run, [rates.get(a, 0.0) for a in AXES], RUN_COLOURS[len(lines) % len(RUN_COLOURS)], "-"))
        published = [b for b in baselines if suite in b.suites]
        paper = [b for b in published if b.name == "CoTinyVLA"]
        others = sorted((b for b in published if b.name != "CoTinyVLA"), key=lambda b: b.suites[suite]["success_rate"])
        for baseline, style in [*((b, "--") for b in paper), *((b, ":") for b in others[-1:])]:
            lines.append((f"{baseline.name} (paper)", [baseline.suites[suite]["axes"][a] for a in AXES], "gray", style))
        for label, values, colour, style in lines:
            axes.plot(angles, [*values, values[0]], style, color=colour, label=label)
        axes.set_xticks(angles[:-1], AXES, fontsize=7)
        axes.set_ylim(0, 100)
        axes.set_title(suite, fontsize=9)
        axes.legend(fontsize=6, loc="lower left", bbox_to_anchor=(-0.1, -0.25))
    return _png(figure)


def level_chart(rows: list[AxisRow]) -> bytes:
    """PNG: per benchmark, run and suite, success % against difficulty level, one line per axis (from the stock
    task's level 0 in the offline suite)."""
    panels = list(dict.fromkeys((r.benchmark, r.run, r.suite) for r in rows))
    figure = Figure(figsize=(4.2 * len(panels), 3.4), layout="constrained")
    FigureCanvasAgg(figure)
    for axes, (benchmark, run, suite) in zip(figure.subplots(1, len(panels), squeeze=False)[0], panels, strict=True):
        mine = [r for r in rows if (r.benchmark, r.run, r.suite) == (benchmark, run, suite) and r.level is not None]
        stock = [(r.level, r.rate) for r in mine if r.axis == STOCK]
        for axis in dict.fromkeys(r.axis for r in mine if r.axis != STOCK):
            points = stock + sorted((r.level, r.rate) for r in mine if r.axis == axis)
            axes.plot([p[0] for p in points], [p[1] for p in points], marker="o", label=axis)
        axes.set_xticks(range(0 if stock else 1, 6))
        axes.set_ylim(0, 100)
        axes.set_xlabel("difficulty level")
        axes.set_ylabel("success %")
        kind = " (offline suite, not LIBERO-Plus)" if benchmark == OFFLINE_SUITE else ""
        axes.set_title(f"{run}: {suite}{kind}", fontsize=8)
        axes.grid(alpha=0.3)
        axes.legend(fontsize=6)
    return _png(figure)


def speed_chart(points: list[SpeedPoint]) -> bytes:
    """PNG: each run's success (Wilson 95% bars) against its input configuration's forward-pass time."""
    figure = Figure(figsize=(5.5, 4), layout="constrained")
    FigureCanvasAgg(figure)
    axes = figure.subplots()
    for index, point in enumerate(points):
        error = [[point.rate - point.wilson_low], [point.wilson_high - point.rate]]
        colour = RUN_COLOURS[index % len(RUN_COLOURS)]
        axes.errorbar(point.forward_ms, point.rate, yerr=error, fmt="o", color=colour, capsize=3)
        label = f"{point.input} ({point.run})"
        axes.annotate(label, (point.forward_ms, point.rate), fontsize=7, xytext=(4, 4), textcoords="offset points")
    axes.set_xlabel("forward pass (ms)")
    axes.set_ylabel("success %")
    axes.set_ylim(0, 100)
    axes.grid(alpha=0.3)
    return _png(figure)
