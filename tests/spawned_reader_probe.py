"""What a `spawn` DataLoader worker sees: run in a fresh interpreter that has not imported the plugin."""

from lerobot.datasets.dataset_reader import DatasetReader


def window_read_of(reader: DatasetReader) -> str:
    """The module whose delta-window read the unpickled ``reader`` uses, and its first sample's window."""
    return f"{DatasetReader._query_hf_dataset.__module__} {reader.get_item(0)['action'].shape}"
