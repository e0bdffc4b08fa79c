"""The files of `cotinyvla report`: markdown, CSV, JSON and the chart of a `Report`, each written atomically."""

from __future__ import annotations

import csv
import io
import json
from dataclasses import asdict
from pathlib import Path

from lerobot_cotinyvla.atomic_files import replace_atomically
from lerobot_cotinyvla.envs.libero_plus import AXES
from lerobot_cotinyvla.envs.perturbations import STOCK
from lerobot_cotinyvla.report.axes import TOTAL, AxisRow, PlusMargin, plus_baselines
from lerobot_cotinyvla.report.plots import axis_radar, level_chart, speed_chart, success_chart
from lerobot_cotinyvla.report.reasoning_consistency import ReasoningConsistency
from lerobot_cotinyvla.report.report import ALL, Report, SuccessRow
from lerobot_cotinyvla.report.runs import LIBERO_PLUS, OFFLINE_SUITE

REPORT_FILES = ("report.md", "report.csv", "report.json", "success_vs_baselines.png")
RADAR_FILE, LEVEL_FILE = "axes_radar.png", "success_vs_level.png"
LIBERO_PLUS_FILES = (RADAR_FILE, LEVEL_FILE)  # an offline-suite run gets the level chart only
SPEED_FILE = "accuracy_vs_forward_time.png"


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
    plus = [row for row in report.axes if row.benchmark == LIBERO_PLUS]
    if plus:  # the paper's radar, against the published LIBERO-Plus methods
        contents.append(axis_radar(plus, plus_baselines()))
        paths.append(out / RADAR_FILE)
    if report.axes:  # success against difficulty level, LIBERO-Plus and offline-suite runs alike
        contents.append(level_chart(report.axes))
        paths.append(out / LEVEL_FILE)
    if report.speed:
        contents.append(speed_chart(report.speed))
        paths.append(out / SPEED_FILE)
    for path, content in zip(paths, contents, strict=True):
        replace_atomically(path, content)
    return paths


def report_csv(report: Report) -> str:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(SuccessRow.__dataclass_fields__), lineterminator="\n")
    writer.writeheader()
    writer.writerows(asdict(row) for row in report.rows)
    return buffer.getvalue()


def report_json(report: Report) -> dict:
    return {
        "confidence": 0.95,
        "baseline_episodes_per_suite": report.protocol.episodes_per_suite,
        "runs": [{"name": r.name, "eval_info": str(r.path), "episodes": len(r.episodes)} for r in report.runs],
        "success": [asdict(row) for row in report.rows],
        "baselines": [asdict(b) for b in report.baselines],
        "margins": [asdict(m) for m in report.margins],
        "no_margins": [asdict(m) for m in report.no_margins],
        "paired": asdict(report.paired) if report.paired else None,
        "axes": [asdict(row) for row in report.axes],
        "libero_plus_margins": [asdict(m) for m in report.plus_margins],
        "accuracy_vs_forward_time": [asdict(p) for p in report.speed],
        "reasoning_consistency": [{**asdict(c), "regression_rate": c.regression_rate} for c in report.consistency],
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
    if report.margins or report.no_margins:
        lines += _margins_markdown(report)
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
    plus = [row for row in report.axes if row.benchmark == LIBERO_PLUS]
    if plus:
        lines += _libero_plus_markdown(plus, report.plus_margins)
    offline = [row for row in report.axes if row.benchmark == OFFLINE_SUITE]
    if offline:
        lines += _offline_suite_markdown(offline)
    if report.speed:
        lines += ["", "## Accuracy against forward time", ""] + _table(
            ["run", "input (third+wrist frames)", "tokens", "forward ms", "success %", "Wilson 95%"],
            [
                [
                    p.run,
                    p.input,
                    str(p.tokens),
                    f"{p.forward_ms:.1f}",
                    f"{p.rate:.1f}",
                    f"[{p.wilson_low:.1f}, {p.wilson_high:.1f}]",
                ]
                for p in report.speed
            ],
        )
    if report.consistency:
        lines += _consistency_markdown(report.consistency)
    return "\n".join(lines) + "\n"


def _margins_markdown(report: Report) -> list[str]:
    """Per run, its margins over the baselines; a suite run by another protocol gets one line saying why it has none."""
    protocol = report.protocol
    lines = ["", "## Margins over the paper's standard LIBERO table", ""]
    for refused in report.no_margins:
        lines.append(
            f"- {refused.run}, {refused.suite}: no margins, as the run does not follow the table's protocol (all "
            f"{protocol.tasks_per_suite} tasks, {protocol.trials_per_task} trials each, episode k from init state k): "
            f"{refused.reason}."
        )
    if report.margins:
        lines += [
            *([""] if report.no_margins else []),
            "Run minus the printed rate, in percentage points, with Newcombe's hybrid score 95% interval. The "
            f"baselines publish percentages only: each is taken as that rate of {protocol.episodes_per_suite} "
            f"episodes, the table's protocol ({protocol.trials_per_task} trials x {protocol.tasks_per_suite} tasks "
            "per suite, episode k from init state k).",
        ]
    for run in report.runs:
        mine = [m for m in report.margins if m.run == run.name]
        if not mine:
            continue
        suites = list(dict.fromkeys(m.suite for m in mine))
        cells = {
            (m.baseline, m.suite): f"{m.baseline_rate:.1f}: {m.margin:+.2f} [{m.low:+.2f}, {m.high:+.2f}]" for m in mine
        }
        lines += ["", f"### {run.name}", ""]
        if not run.records:
            lines += ["No episode records: episode k is taken to start from init state k, lerobot-eval's default.", ""]
        lines += _table(
            ["baseline", *(f"{s} (baseline %: margin [95%])" for s in suites)],
            [
                [b.name, *(cells.get((b.name, s), "n/a") for s in suites)]
                for b in report.baselines
                if any((b.name, s) in cells for s in suites)
            ],
        )
    return lines


def _consistency_markdown(rows: list[ReasoningConsistency]) -> list[str]:
    lines = ["", "## Reasoning consistency (from the episode records)", ""]
    lines += _table(
        ["run", "suite", "episodes", "chunks", "malformed", "truncated", "Phase regressions", "PLAN steps (median)"],
        [
            [c.run, c.suite, str(c.episodes), str(c.chunks), str(c.malformed), str(c.truncated)]
            + [
                f"{c.phase_regressions}/{c.phase_transitions}"
                + (f" ({100 * c.regression_rate:.1f}%)" if c.regression_rate is not None else ""),
                f"{c.plan_steps_median:g}" if c.plan_steps_median is not None else f"n/a ({c.unparsed_plans} unparsed)",
            ]
            for c in rows
        ],
    )
    lines += ["", "THINK Gripper slot against the state measured at the chunk's step (chunks whose THINK parses):", ""]
    lines += _table(
        ["run", "suite", "measured", "chunks", "THINK agrees", "agreement %"],
        [
            [c.run, c.suite, g.measured, str(g.chunks), str(g.agreeing), f"{100 * g.rate:.1f}"]
            for c in rows
            for g in c.gripper
        ],
    )
    return lines


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + ["| " + " | ".join(r) + " |" for r in rows]


def _interval(row: SuccessRow) -> str:
    return f"[{row.wilson_low:.1f}, {row.wilson_high:.1f}]"


def _offline_suite_markdown(rows: list[AxisRow]) -> list[str]:
    """Per run and suite, success per axis and level, the stock task as level 0."""
    lines = [
        "",
        "## Offline robustness suite: success per perturbation axis and level",
        "",
        "Stock LIBERO perturbed in place (`--env.type=cotinyvla_libero_robust`); its axes follow LIBERO-Plus's, "
        "its numbers are not LIBERO-Plus numbers. Success % [Wilson 95%] (episodes).",
    ]
    for run, suite in dict.fromkeys((r.run, r.suite) for r in rows):
        mine = {(r.axis, r.level): r for r in rows if r.run == run and r.suite == suite}
        levels = sorted({level for (axis, level) in mine if level is not None and axis != STOCK})
        stock = mine.get((STOCK, 0))
        cell = _rate_with_interval
        table = [
            [axis, cell(stock), *(cell(mine.get((axis, level))) for level in levels), cell(mine[axis, None])]
            for axis in AXES
            if (axis, None) in mine
        ]
        if (TOTAL, None) in mine:
            table.append([TOTAL, cell(stock), *("" for _ in levels), cell(mine[TOTAL, None])])
        header = ["axis", "level 0 (stock)", *(f"level {level}" for level in levels), "all levels"]
        lines += ["", f"### {run}: {suite}", ""] + _table(header, table)
    return lines


def _rate_with_interval(row: AxisRow | None) -> str:
    return "" if row is None else f"{row.rate:.1f} [{row.wilson_low:.1f}, {row.wilson_high:.1f}] ({row.episodes})"


def _libero_plus_markdown(rows: list[AxisRow], margins: list[PlusMargin]) -> list[str]:
    """Per run and suite, the paper's LIBERO-Plus table with the run as its last row; then levels and margins."""
    lines = ["", "## LIBERO-Plus: success per perturbation axis", ""]
    baselines = plus_baselines()
    for run, suite in dict.fromkeys((r.run, r.suite) for r in rows):
        mine = {(r.axis, r.level): r for r in rows if r.run == run and r.suite == suite}
        header = ["method", *AXES, TOTAL]
        table = [
            [b.name, *(f"{b.suites[suite]['axes'][a]:.1f}" for a in AXES), f"{b.suites[suite]['success_rate']:.1f}"]
            for b in baselines
            if suite in b.suites
        ]
        table.append(
            [f"**{run}**"]
            + [
                f"**{mine[a, None].rate:.1f}** [{mine[a, None].wilson_low:.1f}, {mine[a, None].wilson_high:.1f}]"
                if (a, None) in mine
                else "n/a"
                for a in (*AXES, TOTAL)
            ]
        )
        lines += [f"### {run}: {suite}", ""] + _table(header, table)
        levels = sorted({level for (_, level) in mine if level is not None})
        lines += ["", "Success % (episodes) per difficulty level:", ""] + _table(
            ["axis", *(f"level {level}" for level in levels)],
            [
                [axis]
                + [
                    f"{mine[axis, lv].rate:.1f} ({mine[axis, lv].episodes})" if (axis, lv) in mine else ""
                    for lv in levels
                ]
                for axis in AXES
                if (axis, None) in mine
            ],
        )
        lines.append("")
    lines += [
        "Margins of the totals (percentage points, Newcombe's hybrid score 95% interval on the published counts):",
        "",
    ]
    lines += _table(
        ["run", "suite", "baseline", "baseline %", "margin [95%]"],
        [
            [m.run, m.suite, m.baseline, f"{m.baseline_rate:.1f}", f"{m.margin:+.2f} [{m.low:+.2f}, {m.high:+.2f}]"]
            for m in margins
        ],
    )
    return lines
