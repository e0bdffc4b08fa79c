"""Every measured figure in README.md and docs/ points at the results file that holds it, and docs/training.md's
tables are drawn from their data files (the docs' convention, issue 39).

A measured figure is a number with a unit of time, memory, a percentage or a throughput (`18.2 min`, `0.25-0.26 s`,
`12 GiB`, `97%`, `3.5 steps/s`), a measured ratio (`1.37-1.92x`, `2.7 times`: a decimal or a range, where `8x7`,
`64x64` and `4x multisampling` are design), a success count (`4/4`), or a number in a table column whose header
names such a unit (`training min`). Design facts carry no such unit and are not checked. Two kinds of figure are
not measurements and are left out: a bound someone set (the clause names a `target`, `budget` or `limit`: "its
target, 3 of the 4 episodes within 20 minutes"), and an estimate labelled as one in its sentence
(`(estimate: from ...)`).

Each block that holds a figure (a paragraph, a list item, or a table with the paragraph right above it; fenced
code is an example of output and exempt) must link a file under `benchmarks/results/` that exists, names the
command that made it and the machine it ran on, and holds every number of the figure (`18.2 min` in the page,
`18.2` in the file, not `18.25` or `118.2`).
"""

import json
import re
from pathlib import Path

import pytest

from lerobot_cotinyvla.bench.results_tables import MARKER, TABLE_LINE, draw, redraw

REPOSITORY = Path(__file__).resolve().parents[1]
RESULTS = REPOSITORY / "benchmarks" / "results"
PAGES = [REPOSITORY / "README.md", *sorted((REPOSITORY / "docs").glob("*.md"))]
TRAINING = REPOSITORY / "docs" / "training.md"

NUMBER = r"\d+(?:\.\d+)?"
SPAN = rf"{NUMBER}(?:\s?(?:-|–|to)\s?{NUMBER})?"
UNIT = r"(?:minutes?|mins?|seconds?|hours?|ms|s|%|GiB|GB|MiB|MB|KiB|KB|kB|TB|(?:steps|samples|tokens|frames|it)/s)"
DECIMAL_SPAN = rf"(?:\d+\.\d+(?:\s?-\s?{NUMBER})?|\d+\s?-\s?{NUMBER})"
FIGURE = re.compile(
    rf"(?<![\w.]){SPAN}[\s-]?{UNIT}(?![\w/])"  # 18.2 min, 0.25-0.26 s, 20-minute, 97%
    rf"|(?<![\w.]){DECIMAL_SPAN}\s?(?:[x×]|times)(?![\w])"  # 1.10x, 1.37-1.92x, 2.7 times
    r"|(?<![\w./-])\d+/\d+(?![\d/]|\.\d)"  # 4/4
)
UNIT_HEADER = re.compile(rf"(?<![\w.]){UNIT}(?![\w/])|\b(?:min|minutes|ratio)\b")
BOUND = re.compile(r"\b(?:target|budget|limit)s?\b", re.I)
CLAUSE_END = re.compile(r"[.;:](?=\s|$)")
SENTENCE_END = re.compile(r"[.;](?=\s|$)")
LINK = re.compile(r"\]\(([^)\s]+)\)")
INLINE_CODE = re.compile(r"`[^`\n]*`")
CONFIDENCE_LEVEL = re.compile(r"(?:Wilson|confidence)\s+\d+%|\d+%\s+(?:confidence|intervals?|CI)\b")
FENCE = re.compile(r"^```.*?^```[^\n]*$", re.S | re.M)
COMMENT = re.compile(r"<!--.*?-->", re.S)
LIST_ITEM = re.compile(r"^\s*(?:[-*+]|\d+\.)\s")
COMMAND = re.compile(r"`(?:[A-Z_]+=\S+ )*(?:\S*/)?(?:cotinyvla|python3?|bash|pytest|lerobot-[\w-]+|git|setup|run)\b")
MACHINE = re.compile(r"\b(?:machine|EPYC|Xeon|H100|H200|A100|GPU|CPU|cores?)\b", re.I)


def blank_out(pattern: re.Pattern, text: str) -> str:
    """``text`` with every match of ``pattern`` turned into blank lines, so that line numbers stay."""
    return pattern.sub(lambda match: "\n" * match[0].count("\n"), text)


def blocks(text: str) -> list[tuple[int, str, str]]:
    """(first line, kind, text) of each paragraph, list item, heading and table, in order; fenced code left out."""
    found, last = [], "blank"
    for number, line in enumerate(blank_out(COMMENT, blank_out(FENCE, text)).split("\n"), 1):
        kind = (
            "blank" if not line.strip() else
            "heading" if line.startswith("#") else
            "table" if TABLE_LINE.match(line) else
            "item" if LIST_ITEM.match(line) else
            "line"
        )  # fmt: skip
        if (kind == "line" and last in ("line", "item")) or (kind == last == "table"):
            found[-1] = (found[-1][0], found[-1][1], found[-1][2] + "\n" + line)
        elif kind != "blank":
            found.append((number, "paragraph" if kind == "line" else kind, line))
        last = kind
    return found


def exempt(text: str, at: int) -> bool:
    """Whether the figure at ``at`` is a bound someone set or a labelled estimate."""
    clause_start = max((m.end() for m in CLAUSE_END.finditer(text, 0, at)), default=0)
    clause_end = next((m.start() for m in CLAUSE_END.finditer(text, at)), len(text))
    sentence_start = max((m.end() for m in SENTENCE_END.finditer(text, 0, at)), default=0)
    sentence_end = next((m.start() for m in SENTENCE_END.finditer(text, at)), len(text))
    return bool(BOUND.search(text[clause_start:clause_end])) or "estimate:" in text[sentence_start:sentence_end]


def table_column_figures(table: str) -> list[tuple[int, str]]:
    """(line offset, number) of each number in a column whose header names a unit."""
    rows = [[cell.strip() for cell in line.strip("|").split("|")] for line in table.split("\n")]
    columns = [i for i, header in enumerate(rows[0]) if UNIT_HEADER.search(header)]
    return [
        (offset, number)
        for offset, row in enumerate(rows[2:], 2)
        for i in columns
        if i < len(row)
        for number in re.findall(rf"(?<![\w.]){NUMBER}(?![\w])", prose_of(row[i]))
    ]


def prose_of(text: str) -> str:
    """``text`` without what holds no measured figure, at the same offsets: link targets, inline code (flags,
    fields, commands: design facts) and confidence levels."""
    for pattern in (LINK, INLINE_CODE, CONFIDENCE_LEVEL):
        text = pattern.sub(lambda match: " " * len(match[0]), text)
    return text


def measured(figure: str) -> bool:
    """A count n/m with n over m is no success count (`8/2 heads`)."""
    count = re.fullmatch(r"(\d+)/(\d+)", figure)
    return not count or int(count[1]) <= int(count[2])


def figures(kind: str, text: str) -> list[tuple[int, str]]:
    """(line offset, figure) of the measured figures of a block; a table's header names columns, not figures."""
    prose = prose_of(text)
    found = [
        (offset, m[0])
        for m in FIGURE.finditer(prose)
        if (offset := prose.count("\n", 0, m.start())) or kind != "table"
        if measured(m[0]) and not exempt(prose, m.start())
    ]
    return found + (table_column_figures(text) if kind == "table" else [])


def results_links(page: Path, text: str, results: Path) -> set[Path]:
    """The files under ``results`` that ``text`` (on ``page``) links."""
    targets = (target.split("#")[0] for target in LINK.findall(text))
    paths = {(page.parent / target).resolve() for target in targets if target and not re.match(r"[a-z]+:", target)}
    return {path for path in paths if path.is_relative_to(results)}


def json_keys(value) -> set[str]:
    if isinstance(value, dict):
        return set(value).union(*map(json_keys, value.values()))
    return set().union(*map(json_keys, value)) if isinstance(value, list) else set()


def names_command_and_machine(path: Path) -> bool:
    """Whether a results file says what made it and where: a JSON's `command` and `machine` fields, or in markdown
    a command in backticks and a machine."""
    text = path.read_text()
    if path.suffix == ".json":
        return {"command", "machine"} <= json_keys(json.loads(text))
    return bool(COMMAND.search(text) and MACHINE.search(text))


def holds(path: Path, figure: str) -> bool:
    """Whether a results file holds every number of ``figure`` (a count as it is written), not inside a longer
    number or word (a commit hash)."""
    count = re.fullmatch(r"\d+/\d+", figure)
    numbers = [figure] if count else re.findall(NUMBER, figure)
    text = path.read_text()
    return all(re.search(rf"(?<![\w./]){re.escape(n)}(?![\d/]|\.\d)", text) for n in numbers)


def unbacked_figures(page: Path, results: Path = RESULTS) -> list[str]:
    """'line: figure (why)' for each measured figure of ``page`` that no file it links under ``results`` backs."""
    problems, previous = [], None
    for line, kind, text in blocks(page.read_text()):
        context = text + ("\n" + previous[2] if kind == "table" and previous and previous[1] == "paragraph" else "")
        links = results_links(page, context, results)
        problems += [f"{line}: {path.relative_to(results)} does not exist" for path in links if not path.exists()]
        evidence = [path for path in links if path.is_file() and names_command_and_machine(path)]
        for offset, figure in figures(kind, text):
            if not links:
                problems.append(f"{line + offset}: {figure!r} (the block links no file under benchmarks/results)")
            elif not any(holds(path, figure) for path in evidence):
                names = sorted(str(path.relative_to(results)) for path in links)
                problems.append(f"{line + offset}: {figure!r} (not in {names} with a command and a machine)")
        previous = (line, kind, text)
    return problems


@pytest.mark.parametrize("page", PAGES, ids=lambda page: str(page.relative_to(REPOSITORY)))
def test_every_measured_figure_points_at_a_results_file_that_holds_it(page):
    problems = unbacked_figures(page)
    assert problems == [], "\n".join(problems)


@pytest.mark.parametrize(
    ("text", "found"),
    [
        (
            "4/4 in 14.8 minutes, 0.25-0.26 s a step, 20-minute runs",
            ["4/4", "14.8 minutes", "0.25-0.26 s", "20-minute"],
        ),
        (
            "1.37-1.92x, 2.7 times less, 12 GiB, 97%, 3.5 steps/s",
            ["1.37-1.92x", "2.7 times", "12 GiB", "97%", "3.5 steps/s"],
        ),
        ("an 8x7 chunk of 64x64 frames, 4x multisampling, 10 steps, seed 7, a 280-step cap, LeRobot 0.7.1", []),
        (
            "Its target, 3 of 4 within 20 minutes: 4/4 in 18.2 min. About 8 GiB (estimate: from its size).",
            ["4/4", "18.2 min"],
        ),
    ],
)
def test_the_finder_takes_measured_figures_and_leaves_design_facts_bounds_and_estimates(text, found):
    assert [figure for _, figure in figures("paragraph", text)] == found


def page_with_results(tmp_path: Path, page_text: str, results: dict[str, str]) -> Path:
    """A docs page beside a benchmarks/results folder holding ``results`` (name: text)."""
    page, folder = tmp_path / "docs" / "page.md", tmp_path / "benchmarks" / "results"
    folder.mkdir(parents=True)
    page.parent.mkdir()
    page.write_text(page_text)
    for name, text in results.items():
        (folder / name).write_text(text)
    return page


MEASURED = "Command: `.venv/bin/cotinyvla quickstart`, on the 2-core session machine: 4/4 in 14.8 min, 11.5 training.\n"
LINKED = "[the run](../benchmarks/results/run.md)"


@pytest.mark.parametrize(
    ("page_text", "result", "problem"),
    [
        (f"It solved 4/4 in 14.8 min {LINKED}.\n", MEASURED, None),
        ("It solved 4/4 in 14.8 min.\n", MEASURED, "1: '4/4' (the block links no file under benchmarks/results)"),
        (f"It solved 4/4 in 14.9 min {LINKED}.\n", MEASURED, "1: '14.9 min' (not in ['run.md'] with a command"),
        (f"It took 4.8 min {LINKED}.\n", MEASURED, "1: '4.8 min' (not in ['run.md']"),  # 4.8 is not 14.8
        (f"It took 14.8 min {LINKED}.\n", MEASURED.replace("14.8", "14.85"), "1: '14.8 min' (not in"),  # nor 14.85
        (f"It solved 93% {LINKED}.\n", MEASURED + "At commit aa3ed93.\n", "1: '93%' (not in"),  # nor a commit hash
        (f"4/4 in 14.8 min {LINKED}.\n", "4/4 in 14.8 min on the machine.\n", "1: '4/4' (not in ['run.md'] with a"),
        (f"Runs {LINKED}:\n\n| run | training min |\n|---|---|\n| a | 11.5 |\n", MEASURED, None),
        (f"Runs {LINKED}:\n\n| run | training min |\n|---|---|\n| a | 11.6 |\n", MEASURED, "5: '11.6' (not in"),
        ("Runs:\n\n```text\n4/4 in 14.8 min\n```\n", MEASURED, None),
        ("It solved 4/4 [gone](../benchmarks/results/gone.md).\n", MEASURED, "1: gone.md does not exist"),
    ],
)
def test_a_figure_needs_a_linked_results_file_with_its_number_command_and_machine(tmp_path, page_text, result, problem):
    page = page_with_results(tmp_path, page_text, {"run.md": result})
    problems = unbacked_figures(page, tmp_path / "benchmarks" / "results")
    if problem is None:
        assert problems == []
    else:
        assert [p for p in problems if p.startswith(problem)], problems


@pytest.mark.parametrize("page", [TRAINING, TRAINING.with_name("closed_loop_test.md")], ids=lambda page: page.name)
def test_the_tables_of_the_training_pages_are_drawn_from_their_data_files(page):
    text = page.read_text()
    lines = text.split("\n")
    starts = [i for i, line in enumerate(lines) if TABLE_LINE.match(line) and not TABLE_LINE.match(lines[i - 1])]
    assert starts and [i for i in starts if not MARKER.fullmatch(lines[i - 1])] == [], "a table with no data file"
    assert redraw(text, page.parent) == text


def test_the_peer_data_file_holds_the_table_its_benchmark_wrote():
    drawn = draw("peer", RESULTS / "closed_loop_peer_cpu.json", None, RESULTS)
    assert "\n".join(drawn) in (RESULTS / "closed_loop_peer_cpu.md").read_text()


def test_docs_training_md_is_a_short_page():
    assert len(TRAINING.read_bytes()) < 15_000  # under 15 KB, whichever KB
