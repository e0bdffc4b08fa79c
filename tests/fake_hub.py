"""The Hub's network, faked at `HfApi`: uploads land in a local cache in huggingface_hub's own layout.

Everything else is real: LeRobot's and our upload code build the folder and call `create_repo` /
`upload_folder` (their allow/ignore patterns applied with huggingface_hub's own filter), and
`from_pretrained(repo_id, cache_dir=...)` under HF_HUB_OFFLINE=1 resolves the files through
huggingface_hub's download code (`snapshot_download`, `hf_hub_download`) from that cache.
Run as a script, it installs the fake and then runs `lerobot-train` with the remaining arguments.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import sys
from pathlib import Path
from types import SimpleNamespace

from huggingface_hub import HfApi
from huggingface_hub.hf_api import RepoUrl
from huggingface_hub.utils import filter_repo_objects

ENDPOINT = "https://huggingface.co"


class FakeHub:
    def __init__(self, cache: Path):
        self.cache = Path(cache)
        self.log = self.cache / "uploads.jsonl"  # one line per commit: repo, message, files

    def repo_folder(self, repo_id: str) -> Path:
        return self.cache / f"models--{repo_id.replace('/', '--')}"

    def snapshot(self, repo_id: str) -> Path:
        folder = self.repo_folder(repo_id)
        return folder / "snapshots" / (folder / "refs" / "main").read_text()

    def commits(self) -> list[dict]:
        return [json.loads(line) for line in self.log.read_text().splitlines()] if self.log.is_file() else []

    def create_repo(self, repo_id: str, **kwargs) -> RepoUrl:
        return RepoUrl(f"{ENDPOINT}/{repo_id}", endpoint=ENDPOINT)

    def upload_folder(self, *, repo_id, folder_path, allow_patterns=None, ignore_patterns=None, **kwargs):
        folder, source = self.repo_folder(repo_id), Path(folder_path)
        commit = hashlib.sha1(f"{repo_id}:{len(self.commits())}".encode()).hexdigest()
        snapshot = folder / "snapshots" / commit
        refs = folder / "refs" / "main"
        if refs.is_file():  # a commit keeps the files it does not replace
            shutil.copytree(folder / "snapshots" / refs.read_text(), snapshot)
        names = [p.relative_to(source).as_posix() for p in sorted(source.rglob("*")) if p.is_file()]
        uploaded = list(filter_repo_objects(names, allow_patterns=allow_patterns, ignore_patterns=ignore_patterns))
        for name in uploaded:
            (snapshot / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source / name, snapshot / name)
        refs.parent.mkdir(parents=True, exist_ok=True)
        refs.write_text(commit)
        entry = {"repo_id": repo_id, "message": kwargs.get("commit_message"), "files": uploaded}
        with self.log.open("a") as log:
            log.write(json.dumps(entry) + "\n")
        return SimpleNamespace(repo_url=RepoUrl(f"{ENDPOINT}/{repo_id}", endpoint=ENDPOINT), oid=commit)

    def install(self, monkeypatch=None) -> None:
        def create_repo(api, repo_id, **kwargs):
            return self.create_repo(repo_id, **kwargs)

        def upload_folder(api, **kwargs):
            return self.upload_folder(**kwargs)

        for name, fake in (("create_repo", create_repo), ("upload_folder", upload_folder)):
            if monkeypatch is None:
                setattr(HfApi, name, fake)
            else:
                monkeypatch.setattr(HfApi, name, fake)


if __name__ == "__main__":
    FakeHub(Path(sys.argv[1])).install()
    from lerobot.scripts.lerobot_train import main

    sys.argv = ["lerobot-train", *sys.argv[2:]]
    main()
