"""CoTinyVLA's dataset columns: PLAN, THINK and paraphrases as LeRobot `language_persistent` rows.

LeRobot 0.6 keeps `language_persistent` through its batch conversion and collates it as lists, so the
CoT fields ride in that column (one list of rows per frame, the same list for every frame of an
episode, see `lerobot.datasets.language`):

| style      | role      | timestamp                 | content                                   |
|------------|-----------|---------------------------|-------------------------------------------|
| `plan`     | assistant | 0.0                       | the PLAN, `1. subgoal` per line           |
| `subtask`  | assistant | start of the labelled chunk | the THINK, three lines (reasoning.py)   |
| `task_aug` | user      | 0.0                       | one paraphrase of the episode instruction |

A frame's THINK is the `subtask` row with the latest timestamp at or before the frame's own, so chunks
between two labelled ones reuse the most recent label.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from lerobot.datasets.io_utils import write_table_one_row_group_per_episode
from lerobot.datasets.language import (
    LANGUAGE_EVENTS,
    LANGUAGE_PERSISTENT,
    language_feature_info,
)
from lerobot.datasets.language_render import active_at

from lerobot_cotinyvla.errors import InputError, InputNotFoundError
from lerobot_cotinyvla.reasoning import format_plan, parse_plan, parse_think

INFO_PATH = Path("meta/info.json")
COMMIT_RECORD = Path("meta/cot_columns.commit.json")
THINK_LABELS_PER_EPISODE = 10
PLAN_STYLE, THINK_STYLE, PARAPHRASE_STYLE = "plan", "subtask", "task_aug"


def language_row(style: str, content: str, timestamp: float = 0.0, role: str = "assistant") -> dict:
    return {
        "role": role,
        "content": content,
        "style": style,
        "timestamp": float(timestamp),
        "camera": None,
        "tool_calls": None,
    }


def labelled_chunk_starts(num_frames: int, chunk_size: int, every_chunk: bool = False) -> list[int]:
    """First frames of the chunks an episode's THINKs label: 10 uniformly spaced ones (the paper's
    budget for a VLM teacher; fewer if the episode is short), or with ``every_chunk`` all of them."""
    num_chunks = max(1, -(-num_frames // chunk_size))
    if every_chunk:
        return [c * chunk_size for c in range(num_chunks)]
    return sorted({int(c) * chunk_size for c in np.linspace(0, num_chunks - 1, THINK_LABELS_PER_EPISODE)})


def episode_rows(plan: list[str] | None, thinks: list[tuple[float, str]], paraphrases: list[str]) -> list[dict]:
    """The rows of one episode, validated against the schema (THINK steps index the PLAN)."""
    rows = []
    num_steps = None
    if plan is not None:
        plan_text = format_plan(plan)
        num_steps = len(parse_plan(plan_text))
        rows.append(language_row(PLAN_STYLE, plan_text))
    for timestamp, think in sorted(thinks):
        parse_think(think, num_steps)
        rows.append(language_row(THINK_STYLE, think, timestamp))
    rows.extend(language_row(PARAPHRASE_STYLE, text, role="user") for text in paraphrases)
    return rows


def write_cot_columns(root: str | Path, rows_by_episode: dict[int, list[dict]]) -> None:
    """Write the rows into every data file of the dataset at ``root``, replacing earlier ones.

    Atomic across files: every new file (the data files and `meta/info.json`) is written and synced
    beside the old one first, a failure there leaves the dataset as it was; then a commit record
    listing the moves is written, the files are moved into place and the record removed. A crash
    while they move leaves the record, and `finish_interrupted_write` (which the next write, and
    `cotinyvla annotate`, run first) completes the moves; readers of the columns refuse a dataset
    with a record.
    """
    root = Path(root)
    finish_interrupted_write(root)
    info = json.loads((root / INFO_PATH).read_text())
    data_files = sorted((root / "data").glob("chunk-*/file-*.parquet"))
    if not data_files:
        raise InputNotFoundError(f"{root} has no data/chunk-*/file-*.parquet files: not a LeRobotDataset v3")
    staged: list[tuple[Path, Path]] = []
    try:
        for path in data_files:
            table = pq.read_table(path)
            table = table.drop_columns([c for c in (LANGUAGE_PERSISTENT, LANGUAGE_EVENTS) if c in table.column_names])
            episodes = table.column("episode_index").to_pylist()
            persistent = pa.array([rows_by_episode.get(episode, []) for episode in episodes])
            events = pa.array([[] for _ in episodes], type=pa.list_(pa.null()))
            table = table.append_column(LANGUAGE_PERSISTENT, persistent).append_column(LANGUAGE_EVENTS, events)
            staging = path.with_suffix(".parquet.tmp")
            write_table_one_row_group_per_episode(table, staging)
            staged.append((staging, path))
        info["features"].update(language_feature_info())
        info_staging = (root / INFO_PATH).with_suffix(".json.tmp")
        info_staging.write_text(json.dumps(info, indent=4))
        staged.append((info_staging, root / INFO_PATH))
        for staging, _ in staged:
            sync(staging)
        record = root / COMMIT_RECORD
        record_staging = record.with_suffix(".tmp")
        moves = [[str(s.relative_to(root)), str(t.relative_to(root))] for s, t in staged]
        record_staging.write_text(json.dumps({"moves": moves}))
        sync(record_staging)
        record_staging.replace(record)  # the commit point
        sync(record.parent)
    except BaseException:
        for staging, _ in staged:
            staging.unlink(missing_ok=True)
        raise
    finish_interrupted_write(root)


def sync(path: Path) -> None:
    """fsync a file or folder, so a rename after it cannot reach the disk before its contents."""
    descriptor = os.open(path, os.O_RDONLY)
    try:
        os.fsync(descriptor)
    finally:
        os.close(descriptor)


def finish_interrupted_write(root: str | Path) -> bool:
    """Complete the moves of a committed `write_cot_columns` (idempotent); whether there was one."""
    root = Path(root)
    record = root / COMMIT_RECORD
    if not record.is_file():
        return False
    moves = json.loads(record.read_text())["moves"]
    for staging, target in moves:
        if (root / staging).is_file():  # not moved yet
            (root / staging).replace(root / target)
    for folder in {(root / target).parent for _, target in moves}:
        sync(folder)
    record.unlink()
    return True


def check_no_interrupted_write(root: Path) -> None:
    if (root / COMMIT_RECORD).is_file():
        raise RuntimeError(
            f"{root}: a write of the CoT columns was interrupted ({COMMIT_RECORD} is there) and the data files are "
            f"mixed; run `cotinyvla annotate {root}` again, which finishes it first"
        )


@dataclass(frozen=True)
class CoTLabels:
    """The reasoning targets of one training sample."""

    plan: str | None
    think: str | None
    paraphrases: list[str]


def labels_at(rows: list[dict], timestamp: float) -> CoTLabels:
    """PLAN, the THINK active at ``timestamp`` (latest label at or before it) and the paraphrases."""
    plan = active_at(float("inf"), persistent=rows, style=PLAN_STYLE)
    # Timestamps are float32 in the files; a small tolerance keeps a label's own frame on it.
    think = active_at(timestamp + 1e-4, persistent=rows, style=THINK_STYLE)
    paraphrases = [row["content"] for row in rows if row.get("style") == PARAPHRASE_STYLE]
    return CoTLabels(plan["content"] if plan else None, think["content"] if think else None, paraphrases)


class CoTLabelIndex:
    """Per-episode CoT rows of a dataset, looked up by (episode_index, timestamp)."""

    def __init__(self, rows_by_episode: dict[int, list[dict]]):
        self.rows_by_episode = rows_by_episode

    @classmethod
    def from_dataset(cls, root: str | Path) -> CoTLabelIndex:
        check_no_interrupted_write(Path(root))
        rows_by_episode: dict[int, list[dict]] = {}
        for path in sorted((Path(root) / "data").glob("chunk-*/file-*.parquet")):
            if LANGUAGE_PERSISTENT not in pq.read_schema(path).names:
                raise InputError(f"{path}: no '{LANGUAGE_PERSISTENT}' column; annotate the dataset first")
            table = pq.read_table(path, columns=["episode_index", LANGUAGE_PERSISTENT])
            episodes = table.column("episode_index").to_pylist()
            column = table.column(LANGUAGE_PERSISTENT)
            for row, episode in enumerate(episodes):
                if episode not in rows_by_episode:
                    rows_by_episode[episode] = column[row].as_py() or []
        return cls(rows_by_episode)

    def episodes_without_paraphrases(self) -> list[int]:
        return sorted(
            episode
            for episode, rows in self.rows_by_episode.items()
            if not any(row["style"] == PARAPHRASE_STYLE for row in rows)
        )

    def labels(self, episode_index: int, timestamp: float) -> CoTLabels:
        if episode_index not in self.rows_by_episode:
            raise KeyError(f"episode {episode_index} has no CoT rows in the dataset's '{LANGUAGE_PERSISTENT}' column")
        return labels_at(self.rows_by_episode[episode_index], timestamp)
