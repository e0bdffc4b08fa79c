"""What a `lerobot-eval` run leaves in its output folder, as the report and the LIBERO-Plus merge find it:
``eval_info.json`` (lerobot-eval's own, for any policy) and, beside it, the records folder that
``--env.records_dir=OUTPUT_DIR/records`` fills."""

from __future__ import annotations

from pathlib import Path

RECORDS_FOLDER = "records"  # beside eval_info.json: where `--env.records_dir` is expected


def eval_info_file(path: str | Path) -> Path:
    """The ``eval_info.json`` of a run given as its output folder or as the file itself."""
    return Path(path) / "eval_info.json" if Path(path).is_dir() else Path(path)
