"""The torch and transformers versions this package is tested with, checked when it is imported.

The inference engine extends private internals of both: transformers' hybrid cache and static cache
(`policy/kernels/hybrid_cache.py`, `policy/inference/generation_graphs.py`) and torch's oneDNN ops
(`policy/kernels/prepacked_linear.py`). A new minor release can change those without notice, and
the engine would then compute something else rather than fail. So an untested version stops the
import with a message that says what to install. `COTINYVLA_ALLOW_UNTESTED_VERSIONS=1` lets you
try one anyway (the test suite then tells you whether it works). `pyproject.toml` pins the same
ranges; a test keeps the two in step.
"""

from __future__ import annotations

import os
import warnings

import torch
import transformers
from packaging.specifiers import SpecifierSet
from packaging.version import Version

TESTED_VERSIONS = {
    "torch": SpecifierSet(">=2.11,<2.12"),
    "transformers": SpecifierSet(">=5.5,<5.6"),
}
ALLOW_UNTESTED = "COTINYVLA_ALLOW_UNTESTED_VERSIONS"


def untested_versions(installed: dict[str, str]) -> list[str]:
    """One line per package whose installed version is outside the tested range."""
    return [
        f"{name} {installed[name]} is installed; lerobot-cotinyvla is tested with {name}{tested}"
        for name, tested in TESTED_VERSIONS.items()
        if Version(installed[name]).base_version not in tested
    ]


def require_tested_versions() -> None:
    # PEFT (LeRobot's `--peft.*`) warns on import that it will drop transformers < 5.6; this package
    # pins 5.5 on purpose (above), so the warning is not the user's to act on.
    warnings.filterwarnings("ignore", message="Support for Transformers < 5.6 is deprecated", category=FutureWarning)
    problems = untested_versions({"torch": torch.__version__.split("+")[0], "transformers": transformers.__version__})
    if problems and os.environ.get(ALLOW_UNTESTED) != "1":
        pins = " ".join(f"'{name}{tested}'" for name, tested in TESTED_VERSIONS.items())
        raise ImportError(
            "; ".join(problems) + f". Install the tested versions (pip install {pins}), or set {ALLOW_UNTESTED}=1 to "
            "try this one at your own risk: the engine relies on private internals that change between minor releases."
        )
