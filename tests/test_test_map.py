"""tests/README.md's map finds a module's tests: every source module has a row, every row names a module and
test files that exist, and every test file is on the map."""

import re
from pathlib import Path

TESTS = Path(__file__).parent
SOURCE = TESTS.parent / "src"
MAP = TESTS / "README.md"
ROW = re.compile(r"^\| `([^`]+)`[^|]* \| (.+) \|$", flags=re.M)  # | `module` (what) | `test_a.py`, `test_b.py` |


def mapped() -> dict[str, list[str]]:
    """The map's rows: module (or file) -> the test files it names."""
    return {row: re.findall(r"`(test_\w+\.py)`", tests) for row, tests in ROW.findall(MAP.read_text())}


def test_every_source_module_has_a_row_and_every_row_a_module_or_file():
    modules = {p.relative_to(SOURCE).as_posix() for p in SOURCE.glob("*/**/*.py") if ".egg-info" not in p.as_posix()}
    rows = set(mapped())
    assert sorted(modules - rows) == []
    not_modules = {row for row in rows - modules if not (TESTS.parent / row.removesuffix("/")).exists()}
    assert sorted(not_modules) == []


def test_every_test_file_the_map_names_exists_and_every_test_file_is_named():
    named = {test for tests in mapped().values() for test in tests}
    assert sorted(test for test in named if not (TESTS / test).is_file()) == []
    assert sorted(p.name for p in TESTS.glob("test_*.py") if p.name not in named) == []
