"""LeRobot 0.7's single-column reads of delta windows, installed on LeRobot 0.6's dataset reader.

A policy with an action chunk asks `LeRobotDataset` for the rows after each sample (CoTinyVLA: the 8
actions of its chunk). LeRobot 0.6's `DatasetReader` reads them as `hf_dataset[key][rows]`, but it
gives `hf_dataset` a custom transform, and since datasets 4.4 a column of such a dataset fetches and
decodes whole rows: every camera frame embedded in the parquet files and the language columns of all
8 rows, to return 8 x 7 floats. On the quickstart's recording that was 17 of a sample's 28 ms in the
data worker. LeRobot 0.7 reads through a cached `select_columns` view of each key instead (a schema
projection that keeps the transform, huggingface/lerobot#4314); this module gives 0.6's reader the
same read path for the delta window and for the timestamps of video frames. The values are the same;
only what is decoded to get them changes.

`lerobot_cotinyvla` installs it when it is imported (`lerobot-train` imports the plugin before it
builds its dataset); on LeRobot 0.7 and later, which read this way themselves, it does nothing.
`lerobot-train` starts its data workers with `spawn`: fresh interpreters that import what unpickling
the dataset needs and no plugin. So an installed reader pickles through `rebuild_reader`, and
unpickling it in a worker imports this package and installs the reads there too.
"""

from __future__ import annotations

import datasets
import lerobot
import torch
from lerobot.datasets.dataset_reader import DatasetReader
from packaging.version import Version

FIRST_LEROBOT_WITH_COLUMN_VIEWS = Version("0.7")
COLUMN_VIEWS = "_cotinyvla_column_views"  # the reader's attribute that caches its views
# LeRobot's own reads, which `install_column_view_reads` replaces (`benchmarks/training_step_cpu.py` times both).
LEROBOT_READS = (DatasetReader._query_hf_dataset, DatasetReader._get_query_timestamps)


def column_view(reader: DatasetReader, key: str) -> datasets.Dataset:
    """``reader.hf_dataset`` projected to ``key``, cached on the reader while its dataset and transform stay."""
    hf_dataset = reader.hf_dataset
    transform = hf_dataset._format_kwargs.get("transform")
    views = reader.__dict__.setdefault(COLUMN_VIEWS, {})
    cached = views.get(key)
    if cached is None or cached[0] is not hf_dataset or cached[1] is not transform:
        cached = views[key] = (hf_dataset, transform, hf_dataset.select_columns(key))
    return cached[2]


def _relative(reader: DatasetReader, indices: list[int]) -> list[int]:
    if reader._absolute_to_relative_idx is None:
        return indices
    return [reader._absolute_to_relative_idx[index] for index in indices]


def query_hf_dataset(self: DatasetReader, query_indices: dict[str, list[int]]) -> dict:
    """`DatasetReader._query_hf_dataset`, each key's rows read from its own column view."""
    return {
        key: torch.stack(column_view(self, key)[_relative(self, rows)][key])
        for key, rows in query_indices.items()
        if key not in self._meta.video_keys
    }


def query_timestamps(self: DatasetReader, current_ts: float, query_indices: dict[str, list[int]] | None = None) -> dict:
    """`DatasetReader._get_query_timestamps`, the frames' timestamps read from the timestamp column alone."""
    timestamps = {}
    for key in self._meta.video_keys:
        if query_indices is not None and key in query_indices:
            rows = _relative(self, query_indices[key])
            timestamps[key] = torch.stack(column_view(self, "timestamp")[rows]["timestamp"]).tolist()
        else:
            timestamps[key] = [current_ts]
    return timestamps


def rebuild_reader(state: dict) -> DatasetReader:
    """A pickled `DatasetReader` again; in a spawned worker, importing this module installed the reads."""
    reader = DatasetReader.__new__(DatasetReader)
    reader.__dict__.update(state)
    return reader


def reduce_reader(self: DatasetReader) -> tuple:
    return rebuild_reader, ({name: value for name, value in self.__dict__.items() if name != COLUMN_VIEWS},)


def install_column_view_reads() -> bool:
    """Give LeRobot 0.6's `DatasetReader` the single-column reads; False where LeRobot has its own."""
    if Version(lerobot.__version__) >= FIRST_LEROBOT_WITH_COLUMN_VIEWS:
        return False
    DatasetReader._query_hf_dataset = query_hf_dataset
    DatasetReader._get_query_timestamps = query_timestamps
    DatasetReader.__reduce__ = reduce_reader
    return True
