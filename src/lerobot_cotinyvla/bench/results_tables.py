"""Tables of the docs drawn from the data files in `benchmarks/results/`, as `cotinyvla report` draws its tables
from episode records, so that a table cannot drift from the measurement it shows.

A page marks each drawn table with a comment that names the view and the data file (relative to the page), and
an argument where the view takes one; the table follows on the next line:

    <!-- results-table: runs ../benchmarks/results/training_runs_cpu.json quickstart -->
    | run | steps | ... |

`redraw` redraws every marked table of a page; `python -m lerobot_cotinyvla.bench.results_tables PAGE...` writes
the pages back after a data file changed, and `tests/test_docs_numbers.py` fails on a page whose tables differ
from their redrawing.
"""

from __future__ import annotations

import argparse
import json
import os
import re
from collections.abc import Callable
from pathlib import Path

from lerobot_cotinyvla.bench.report import table
from lerobot_cotinyvla.errors import InputError, InputNotFoundError

MARKER = re.compile(r"^<!-- results-table: (?P<view>\S+) (?P<path>\S+)(?: (?P<argument>[^>]+?))? -->$", re.M)
TABLE_LINE = re.compile(r"^\|.*\|$")


def field(record: dict, name: str, where: str):
    """``record[name]``, or an error naming the field and the record it is missing from."""
    if name not in record:
        raise InputError(f"{where}: no field {name!r} (it has {sorted(record)})")
    return record[name]


def minutes(value: float | None) -> str:
    """As the data file writes it (17, 11.5, 10.0): a figure of the page is then a string of its file."""
    return "" if value is None else str(value)


def peer_table(data: dict, argument: str | None, link: Callable[[str], str]) -> list[str]:
    """LeRobot's ACT beside the CPU preset (`benchmarks/closed_loop_peer.py`): one row per checkpoint."""
    rows = [
        [
            field(row, "policy", "peer row"),
            str(field(row, "training_steps", "peer row")),
            minutes(field(row, "training_minutes", "peer row")),
            field(row, "training_init_states", "peer row"),
            field(row, "held_out_init_states", "peer row"),
        ]
        for row in field(data, "rows", "peer data")
    ]
    header = ["policy", "training steps", "training minutes", "training init states (0, 1)"]
    return table([*header, "held-out init states (2, 3)"], rows)


def runs_table(data: dict, group: str | None, link: Callable[[str], str]) -> list[str]:
    """The runs of one group (the argument) of a runs file: setting, code, steps, minutes, machine use, success."""
    runs = field(data, "runs", "runs data")
    groups = list(dict.fromkeys(field(run, "group", "run") for run in runs))
    if group not in groups:
        raise InputError(f"runs table: group {group!r} is not in the data; it has {groups}")
    rows = [
        [
            field(run, "setting", "run") + (f" ({run['code']})" if run.get("code") else ""),
            str(field(run, "steps", "run")),
            minutes(field(run, "training_minutes", "run")),
            minutes(field(run, "total_minutes", "run")),
            field(run, "on_the_machine", "run") or "",
            field(run, "solved", "run"),
        ]
        for run in runs
        if run["group"] == group
    ]
    return table(["run", "steps", "training min", "all min", "on the machine", "solved"], rows)


def preset_sources() -> dict[str, Callable[[str], str]]:
    """How the preset column reads a setting from the code, per kind: `quickstart.CPU_PRESET`'s flags, the
    defaults of `cotinyvla quickstart`'s options, quickstart's constants and `QUICKSTART_EXPERT`'s fields."""
    from lerobot_cotinyvla import quickstart
    from lerobot_cotinyvla.quickstart_command import add_quickstart_command

    subcommands = argparse.ArgumentParser().add_subparsers()
    add_quickstart_command(subcommands)
    options = subcommands.choices["quickstart"]
    return {
        "flags": lambda name: f"--{name}={quickstart.CPU_PRESET[name]}",
        "options": lambda name: f"{name} {options.get_default(name.lstrip('-').replace('-', '_'))}",
        "constants": lambda name: f"{name} = {getattr(quickstart, name)!r}",
        "expert": lambda name: f"{name}={getattr(quickstart.QUICKSTART_EXPERT, name)}",
    }


def preset_values(preset: dict, sources: dict[str, Callable[[str], str]]) -> str:
    """The preset column of one choice: each named setting as the code has it, then the choice's text."""
    unknown = set(preset) - {*sources, "text"}
    if unknown:
        raise InputError(f"preset {preset}: no kind {sorted(unknown)}; expected any of {[*sources, 'text']}")
    parts = []
    for kind, read in sources.items():
        for name in preset.get(kind, []):
            try:
                parts.append(f"`{read(name)}`")
            except (KeyError, AttributeError) as missing:
                raise InputError(f"preset {kind} {name!r}: the code defines no such setting") from missing
    return " ".join(filter(None, [", ".join(parts), preset.get("text")]))


def preset_table(data: dict, argument: str | None, link: Callable[[str], str]) -> list[str]:
    """The CPU preset's choices: the paper's setting, the preset's (from the code), what the choice does and the
    results file that measured it."""
    sources, rows = preset_sources(), []
    for choice in field(data, "choices", "preset data"):
        source = field(choice, "measured_in", "choice")
        rows.append(
            [
                field(choice, "setting", "choice"),
                field(choice, "paper", "choice"),
                preset_values(field(choice, "preset", "choice"), sources),
                field(choice, "effect", "choice") + (f" ([{source}]({link(source)}))" if source else ""),
            ]
        )
    return table(["setting", "paper / before", "preset", "what it does"], rows)


VIEWS: dict[str, Callable[[dict, str | None, Callable[[str], str]], list[str]]] = {
    "peer": peer_table,
    "runs": runs_table,
    "preset": preset_table,
}


def draw(view: str, data_file: Path, argument: str | None, page_dir: Path) -> list[str]:
    """The lines of the table ``view`` draws from ``data_file``, its links relative to ``page_dir``."""
    if view not in VIEWS:
        raise InputError(f"results-table: no view {view!r}; the views are {sorted(VIEWS)}")
    if not data_file.is_file():
        raise InputNotFoundError(f"results-table: no data file {data_file}")
    data = json.loads(data_file.read_text())
    return VIEWS[view](data, argument, lambda name: os.path.relpath(data_file.parent / name, page_dir))


def redraw(text: str, page_dir: Path) -> str:
    """``text`` with the table after each marker replaced by its drawing from the marker's data file."""
    lines, out, i = text.split("\n"), [], 0
    while i < len(lines):
        out.append(lines[i])
        marker = MARKER.fullmatch(lines[i])
        i += 1
        if marker:
            out += draw(marker["view"], page_dir / marker["path"], marker["argument"], page_dir)
            while i < len(lines) and TABLE_LINE.match(lines[i]):
                i += 1
    return "\n".join(out)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="Redraw the marked results tables of markdown pages in place.")
    parser.add_argument("pages", nargs="+", type=Path)
    for page in parser.parse_args(argv).pages:
        page.write_text(redraw(page.read_text(), page.parent))


if __name__ == "__main__":
    main()
