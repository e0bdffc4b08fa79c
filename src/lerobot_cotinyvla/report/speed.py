"""Accuracy against forward time in `cotinyvla report`: each run of an input configuration (the paper's 8+8, 4+4,
8+0, 0+8, 1+1 frames) placed at the forward-pass time `cotinyvla bench --what profile` measured for it.

The runs are the user's ablation evaluations; which configuration each one is comes from the command line
(``--input-config RUN=8+8``), since an `eval_info.json` does not say how its policy was configured.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from lerobot_cotinyvla.errors import InputError, InputNotFoundError


@dataclass(frozen=True)
class SpeedPoint:
    run: str
    input: str  # e.g. "8+8": third-person + wrist frames
    forward_ms: float
    tokens: int
    successes: int
    episodes: int
    rate: float  # percent, over all the run's episodes
    wilson_low: float
    wilson_high: float


def read_forward_profile(path: str | Path) -> dict[str, dict]:
    """The profile rows of a `cotinyvla bench` JSON, by input configuration."""
    file = Path(path)
    if not file.is_file():
        raise InputNotFoundError(
            f"--forward-profile: {file}: no such file (write it with cotinyvla bench --what profile)"
        )
    rows = json.loads(file.read_text()).get("forward_profile")
    if not isinstance(rows, list) or not rows:
        raise InputError(f"--forward-profile: {file} has no forward_profile rows (cotinyvla bench --what profile)")
    return {row["input"]: row for row in rows}


def speed_points(overall_rows: dict, profile: dict[str, dict], input_configs: dict[str, str]) -> list[SpeedPoint]:
    """``overall_rows``: each run's pooled SuccessRow by run name; ``input_configs``: run name -> configuration."""
    points = []
    for run, config in input_configs.items():
        if run not in overall_rows:
            raise InputError(f"--input-config: {run} is not one of the RUNs ({', '.join(overall_rows)})")
        if config not in profile:
            raise InputError(f"--input-config: {run}={config}: the profile has {', '.join(profile)}")
        row = overall_rows[run]
        points.append(
            SpeedPoint(
                run,
                config,
                profile[config]["forward_ms"],
                profile[config]["tokens"],
                row.successes,
                row.episodes,
                row.rate,
                row.wilson_low,
                row.wilson_high,
            )
        )
    return points
