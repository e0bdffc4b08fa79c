"""The Hub's network, faked at `HfApi`: uploads land in a local cache in huggingface_hub's own layout.

Everything else is real: LeRobot's and our upload code build the folder and call `create_repo` /
`create_branch` / `upload_folder` (their allow/ignore/delete patterns applied with huggingface_hub's
own filter, under `path_in_repo`, on the branch `revision` names), a model card's validation (the Hub's
`validate-yaml` endpoint: here its metadata must parse again), and `from_pretrained(repo_id,
cache_dir=...)` under HF_HUB_OFFLINE=1 resolves the files of `main` through huggingface_hub's
download code (`snapshot_download`, `hf_hub_download`) from that cache. The fake keeps the Hub's rules
on the arguments it takes, with `HfApi`'s names and defaults: a repo of each `repo_type` is its own
(`repo_type=None` is a model), an existing repo is an error unless `exist_ok`, an upload or a branch needs
its repo (and an upload on another `revision`, its branch). Every repo creation and every commit is
logged with the arguments that decide where and how its files land, for the tests to assert; an
argument the fake does not implement fails the call instead of being dropped. There is no account:
`token` is taken and unused.
Run as a script, it installs the fake and then runs `lerobot-train` with the remaining arguments.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import sys
from pathlib import Path
from types import SimpleNamespace

from huggingface_hub import HfApi, RepoCard
from huggingface_hub.constants import REPO_TYPES_URL_PREFIXES
from huggingface_hub.hf_api import RepoUrl
from huggingface_hub.utils import filter_repo_objects

ENDPOINT = "https://huggingface.co"
CACHE_PREFIX = {"model": "models", "dataset": "datasets", "space": "spaces"}


def repo_url(repo_id: str, repo_type: str | None) -> RepoUrl:
    """The repo's address as the Hub gives it: a dataset's or a space's under its type's prefix."""
    return RepoUrl(f"{ENDPOINT}/{REPO_TYPES_URL_PREFIXES.get(repo_type, '')}{repo_id}", endpoint=ENDPOINT)


class FakeHub:
    def __init__(self, cache: Path):
        self.cache = Path(cache)
        self.log = self.cache / "uploads.jsonl"  # one line per commit: repo, where its files went, the files
        self.repo_log = self.cache / "repos.jsonl"  # one line per create_repo call, with its arguments

    def repo_folder(self, repo_id: str, repo_type: str | None = None) -> Path:
        if (repo_type or "model") not in CACHE_PREFIX:
            raise ValueError(f"repo_type={repo_type!r}: expected one of {sorted(CACHE_PREFIX)} (or None, a model)")
        return self.cache / f"{CACHE_PREFIX[repo_type or 'model']}--{repo_id.replace('/', '--')}"

    def existing_repo_folder(self, repo_id: str, repo_type: str | None) -> Path:
        folder = self.repo_folder(repo_id, repo_type)
        if not folder.is_dir():
            raise FileNotFoundError(f"{repo_type or 'model'} repo {repo_id} does not exist (create_repo first)")
        return folder

    def snapshot(self, repo_id: str, revision: str = "main", repo_type: str | None = None) -> Path:
        folder = self.repo_folder(repo_id, repo_type)
        return folder / "snapshots" / (folder / "refs" / revision).read_text()

    def commits(self) -> list[dict]:
        return [json.loads(line) for line in self.log.read_text().splitlines()] if self.log.is_file() else []

    def created_repos(self) -> list[dict]:
        """Every `create_repo` call, in order: its repo and the arguments that decide what the Hub makes (the
        type as the Hub reads it: None is a model)."""
        return [json.loads(line) for line in self.repo_log.read_text().splitlines()] if self.repo_log.is_file() else []

    def create_repo(
        self, repo_id: str, *, token=None, private: bool | None = None, repo_type=None, exist_ok: bool = False
    ) -> RepoUrl:
        folder = self.repo_folder(repo_id, repo_type)
        entry = {"repo_id": repo_id, "repo_type": repo_type or "model", "private": private, "exist_ok": exist_ok}
        self.cache.mkdir(parents=True, exist_ok=True)
        with self.repo_log.open("a") as log:
            log.write(json.dumps(entry) + "\n")
        if folder.is_dir() and not exist_ok:  # the Hub answers 409 Conflict
            raise FileExistsError(f"{repo_type or 'model'} repo {repo_id} exists (pass exist_ok=True)")
        folder.mkdir(parents=True, exist_ok=True)
        return repo_url(repo_id, repo_type)

    def create_branch(
        self, repo_id: str, *, branch: str, revision=None, token=None, repo_type=None, exist_ok=False
    ) -> None:
        refs = self.existing_repo_folder(repo_id, repo_type) / "refs"
        if (refs / branch).is_file():
            if not exist_ok:
                raise FileExistsError(f"branch {branch} of {repo_id} exists")
            return
        (refs / branch).write_text((refs / (revision or "main")).read_text())

    def upload_folder(
        self,
        *,
        repo_id,
        folder_path,
        path_in_repo=None,
        commit_message=None,
        token=None,
        repo_type=None,
        revision=None,
        allow_patterns=None,
        ignore_patterns=None,
        delete_patterns=None,
        create_pr=None,
    ):
        if create_pr:
            raise NotImplementedError("the fake Hub has no pull requests")
        folder, source = self.existing_repo_folder(repo_id, repo_type), Path(folder_path)
        branch = revision or "main"
        refs = folder / "refs" / branch
        if revision is not None and not refs.is_file():
            raise FileNotFoundError(f"{repo_id} has no branch {revision} (create_branch first)")
        commit = hashlib.sha1(f"{repo_id}:{len(self.commits())}".encode()).hexdigest()
        snapshot = folder / "snapshots" / commit
        if refs.is_file():  # a commit keeps the files it does not replace or delete
            shutil.copytree(folder / "snapshots" / refs.read_text(), snapshot)
        prefix = f"{path_in_repo.strip('/')}/" if path_in_repo not in (None, "", ".", "./") else ""
        names = [p.relative_to(source).as_posix() for p in sorted(source.rglob("*")) if p.is_file()]
        uploaded = [
            prefix + name
            for name in filter_repo_objects(names, allow_patterns=allow_patterns, ignore_patterns=ignore_patterns)
        ]
        deleted = []
        if delete_patterns is not None and snapshot.is_dir():  # matched relative to path_in_repo, as the Hub does
            remote = [p.relative_to(snapshot).as_posix() for p in sorted(snapshot.rglob("*")) if p.is_file()]
            under = {name.removeprefix(prefix): name for name in remote if name.startswith(prefix)}
            deleted = [
                under[name]
                for name in filter_repo_objects(under, allow_patterns=delete_patterns)
                if under[name] not in uploaded
            ]
            for name in deleted:
                (snapshot / name).unlink()
        for name in uploaded:
            (snapshot / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source / name.removeprefix(prefix), snapshot / name)
        refs.parent.mkdir(parents=True, exist_ok=True)
        refs.write_text(commit)
        entry = {
            "repo_id": repo_id,
            "repo_type": repo_type or "model",
            "revision": revision,
            "path_in_repo": path_in_repo,
            "delete_patterns": delete_patterns,
            "message": commit_message,
            "files": uploaded,
            "deleted": deleted,
        }
        with self.log.open("a") as log:
            log.write(json.dumps(entry) + "\n")
        return SimpleNamespace(repo_url=repo_url(repo_id, repo_type), oid=commit)

    @staticmethod
    def validate_card(card: RepoCard, repo_type: str | None = None) -> None:
        if (repo_type or card.repo_type) not in CACHE_PREFIX:
            raise ValueError(f"unknown repo type {repo_type}")
        RepoCard(str(card))  # its YAML metadata parses

    def install(self, monkeypatch=None) -> None:
        def create_repo(api, repo_id, **kwargs):
            return self.create_repo(repo_id, **kwargs)

        def create_branch(api, repo_id, **kwargs):
            return self.create_branch(repo_id, **kwargs)

        def upload_folder(api, **kwargs):
            return self.upload_folder(**kwargs)

        for name, fake in (
            ("create_repo", create_repo),
            ("create_branch", create_branch),
            ("upload_folder", upload_folder),
        ):
            if monkeypatch is None:
                setattr(HfApi, name, fake)
            else:
                monkeypatch.setattr(HfApi, name, fake)
        if monkeypatch is None:
            RepoCard.validate = self.validate_card
        else:
            monkeypatch.setattr(RepoCard, "validate", self.validate_card)


if __name__ == "__main__":
    FakeHub(Path(sys.argv[1])).install()
    from lerobot.scripts.lerobot_train import main

    sys.argv = ["lerobot-train", *sys.argv[2:]]
    main()
