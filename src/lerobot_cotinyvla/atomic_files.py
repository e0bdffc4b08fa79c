"""Files written so that a reader sees the old content or the new, never half: the report's files, the merged
LIBERO-Plus run and the robustness grid go through here."""

from __future__ import annotations

import os
import secrets
from pathlib import Path


def replace_atomically(path: Path, content: bytes) -> None:
    """Written beside ``path`` and renamed over it, so a reader sees the old file or the new one, never half."""
    staging = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
    try:
        with open(staging, "xb") as file:
            file.write(content)
            file.flush()
            os.fsync(file.fileno())
        os.replace(staging, path)
    finally:
        staging.unlink(missing_ok=True)
