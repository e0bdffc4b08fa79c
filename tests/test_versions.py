"""An untested torch or transformers stops the import with a message that says what to install."""

import os
import subprocess
import sys
import tomllib
from pathlib import Path

from packaging.requirements import Requirement

from lerobot_cotinyvla.versions import ALLOW_UNTESTED, TESTED_VERSIONS

PYPROJECT = Path(__file__).resolve().parents[1] / "pyproject.toml"


def import_with_transformers_version(version: str, **env) -> subprocess.CompletedProcess:
    code = f"import transformers; transformers.__version__ = {version!r}; import lerobot_cotinyvla"
    environment = {key: value for key, value in os.environ.items() if key != ALLOW_UNTESTED} | env
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=environment)


def test_a_new_transformers_minor_fails_at_import_naming_the_tested_range():
    result = import_with_transformers_version("5.6.0")
    assert result.returncode != 0
    assert "transformers 5.6.0 is installed" in result.stderr
    assert f"transformers{TESTED_VERSIONS['transformers']}" in result.stderr


def test_a_patch_release_of_the_tested_minor_imports():
    assert import_with_transformers_version("5.5.99").returncode == 0


def test_the_untested_version_can_be_allowed_explicitly():
    assert import_with_transformers_version("5.6.0", **{ALLOW_UNTESTED: "1"}).returncode == 0


def test_pyproject_pins_the_tested_ranges():
    requirements = [Requirement(r) for r in tomllib.loads(PYPROJECT.read_text())["project"]["dependencies"]]
    pins = {r.name: r.specifier for r in requirements if r.name in TESTED_VERSIONS}
    assert pins == TESTED_VERSIONS
