"""Hub publishing offline: the network is the only fake (`tests/support/fake_hub.py`); uploads and downloads are
real code."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from lerobot_cotinyvla.cli import main as cotinyvla
from lerobot_cotinyvla.policy.hub import model_card
from lerobot_cotinyvla.policy.modeling_cotinyvla import CoTinyVLAPolicy
from tests.support import fake_hub
from tests.support.batches import env_observation
from tests.support.cli_runs import tiny_policy_args
from tests.support.fake_hub import FakeHub

REPO_ID = "you/cotinyvla-tiny"


@pytest.fixture(scope="module")
def pushed(tmp_path_factory, tiny_backbone, dataset_root):
    """`lerobot-train --policy.push_to_hub=true` (LeRobot's own end-of-training push) into the fake Hub."""
    work = tmp_path_factory.mktemp("hub")
    hub = FakeHub(work / "hub_cache")
    args = [
        *tiny_policy_args(tiny_backbone),
        "--policy.push_to_hub=true",
        f"--policy.repo_id={REPO_ID}",
        "--policy.private=true",
        "--dataset.repo_id=local/cotinyvla_test",
        f"--dataset.root={dataset_root}",
        "--batch_size=2",
        "--num_workers=0",
        "--trackio.enable=false",
        "--steps=2",
        "--save_freq=2",
        f"--output_dir={work / 'run'}",
    ]
    env = dict(os.environ, HF_HUB_OFFLINE="1")
    result = subprocess.run(
        [sys.executable, fake_hub.__file__, str(hub.cache), *args], cwd=work, env=env, capture_output=True, text=True
    )
    assert result.returncode == 0, (result.stdout + result.stderr)[-4000:]
    assert f"Model pushed to https://huggingface.co/{REPO_ID}" in result.stdout + result.stderr
    return hub, work / "run" / "checkpoints" / "last" / "pretrained_model"


def files_under(folder: Path) -> set[str]:
    return {p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file()}


def test_lerobot_train_pushes_every_file_the_checkpoint_has(pushed):
    hub, checkpoint = pushed
    assert files_under(hub.snapshot(REPO_ID)) == files_under(checkpoint) | {"README.md"}
    # Each of LeRobot's four pushes makes sure of the repo first: private, as `--policy.private` asks.
    assert hub.created_repos() == [{"repo_id": REPO_ID, "repo_type": "model", "private": True, "exist_ok": True}] * 4
    commits = hub.commits()
    # LeRobot's publish: the policy, its two processors, then the card and train config; all on `main`.
    assert [(c["repo_id"], c["repo_type"], c["revision"], c["path_in_repo"]) for c in commits] == [
        (REPO_ID, "model", None, None)
    ] * 4
    assert [c["delete_patterns"] for c in commits] == [None] * 4 and not any(c["deleted"] for c in commits)
    policy, preprocessor, postprocessor, sidecar = (set(c["files"]) for c in commits)
    # The policy's commit is `save_pretrained`'s folder as it is: `backbone/` with files no pattern names.
    assert {"model.safetensors", "config.json", "backbone/config.json", "backbone/chat_template.jinja"} <= policy
    assert {"policy_preprocessor.json"} <= preprocessor and {"policy_postprocessor.json"} <= postprocessor
    assert sidecar == {"README.md", "train_config.json"}


def test_a_pushed_policy_loads_by_repo_id_and_acts_like_the_checkpoint(pushed):
    from lerobot.processor import PolicyProcessorPipeline

    hub, checkpoint = pushed
    local = CoTinyVLAPolicy.from_pretrained(checkpoint)
    remote = CoTinyVLAPolicy.from_pretrained(REPO_ID, cache_dir=str(hub.cache))
    preprocessors = [
        PolicyProcessorPipeline.from_pretrained(source, config_filename="policy_preprocessor.json", **kwargs)
        for source, kwargs in ((checkpoint, {}), (REPO_ID, {"cache_dir": str(hub.cache)}))
    ]
    observation = env_observation()
    expected = local.predict_action_chunk(preprocessors[0](observation))
    torch.testing.assert_close(remote.predict_action_chunk(preprocessors[1](observation)), expected, rtol=0, atol=0)


def test_lerobot_train_publishes_lerobots_own_card_for_the_policy_type(pushed):
    """LeRobot 0.7's `publish_trained_model` renders its card from its template, with no hook for a policy's
    own: the repo names the policy type and dataset; CoTinyVLA's card comes with `cotinyvla push` (below)."""
    hub, _ = pushed
    card = (hub.snapshot(REPO_ID) / "README.md").read_text()
    assert "library_name: lerobot" in card and "local/cotinyvla_test" in card and "cotinyvla" in card


def test_the_cotinyvla_card_describes_the_model_its_data_and_how_to_evaluate_it(pushed, tmp_path, monkeypatch):
    _, checkpoint = pushed
    hub = FakeHub(tmp_path / "cache")
    hub.install(monkeypatch)
    cotinyvla(["push", str(checkpoint), REPO_ID])
    card = (hub.snapshot(REPO_ID) / "README.md").read_text()
    assert "library_name: lerobot" in card and "local/cotinyvla_test" in card
    assert "8 per view (third-person and wrist), 64x64" in card
    assert "`language_persistent` rows" in card and "`task_aug`" in card
    assert f"lerobot-eval --config_path=configs/env/libero_spatial.yaml --policy.path={REPO_ID}" in card
    assert "No evaluation results are published" in card
    config = json.loads((hub.snapshot(REPO_ID) / "config.json").read_text())
    hub_backbone = model_card("you/x", {**config, "backbone": "Qwen/Qwen3.5-0.8B"}, {}, 900_000_000)
    assert hub_backbone.data.base_model == "Qwen/Qwen3.5-0.8B"
    assert model_card("you/x", config, {}, 1).data.base_model is None  # a local folder is not a Hub model


def test_cotinyvla_push_uploads_an_earlier_checkpoint_with_its_report(pushed, tmp_path, monkeypatch):
    _, checkpoint = pushed
    hub = FakeHub(tmp_path / "cache")
    hub.install(monkeypatch)
    report = tmp_path / "report"
    report.mkdir()
    (report / "report.md").write_text("| suite | successes |\n|---|---|\n| libero_spatial | 3/4 |\n")
    cotinyvla(["push", str(checkpoint), "you/earlier", "--report", str(report)])
    assert files_under(hub.snapshot("you/earlier")) == files_under(checkpoint) | {"README.md"}
    card = (hub.snapshot("you/earlier") / "README.md").read_text()
    assert "| libero_spatial | 3/4 |" in card and "No evaluation results" not in card
    # A public repo, or the one already there (a push over an earlier push is the next test).
    assert hub.created_repos() == [{"repo_id": "you/earlier", "repo_type": "model", "private": None, "exist_ok": True}]
    (commit,) = hub.commits()  # one commit: weights, processors, backbone files and card together
    assert (commit["repo_type"], commit["revision"], commit["path_in_repo"]) == ("model", None, None)
    assert commit["delete_patterns"] is None and set(commit["files"]) == files_under(checkpoint) | {"README.md"}


def test_cotinyvla_push_over_a_lerobot_train_push_gives_the_repo_its_card(pushed, tmp_path, monkeypatch):
    """LeRobot's publish ends with its own card; pushing the checkpoint again puts CoTinyVLA's in its place."""
    trained_hub, checkpoint = pushed
    hub = FakeHub(shutil.copytree(trained_hub.cache, tmp_path / "cache"))
    hub.install(monkeypatch)
    before = files_under(hub.snapshot(REPO_ID))
    cotinyvla(["push", str(checkpoint), REPO_ID])
    snapshot = hub.snapshot(REPO_ID)
    assert files_under(snapshot) == before
    assert "8 per view (third-person and wrist), 64x64" in (snapshot / "README.md").read_text()
    for name in before - {"README.md"}:
        assert (snapshot / name).read_bytes() == (checkpoint / name).read_bytes(), name


def test_cotinyvla_push_private_creates_the_repo_private(pushed, tmp_path, monkeypatch):
    _, checkpoint = pushed
    hub = FakeHub(tmp_path / "cache")
    hub.install(monkeypatch)
    cotinyvla(["push", str(checkpoint), "you/private", "--private"])
    assert [(repo["repo_id"], repo["private"]) for repo in hub.created_repos()] == [("you/private", True)]
    assert files_under(hub.snapshot("you/private")) == files_under(checkpoint) | {"README.md"}


def test_push_refuses_what_is_not_a_checkpoint_and_uploads_nothing(pushed, tmp_path, monkeypatch, capsys):
    _, checkpoint = pushed
    hub = FakeHub(tmp_path / "cache")
    hub.install(monkeypatch)
    with pytest.raises(SystemExit):
        cotinyvla(["push", str(tmp_path), "you/x"])
    assert "missing ['config.json', 'model.safetensors', 'backbone/config.json']" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cotinyvla(["push", str(checkpoint), "you/x", "--report", str(tmp_path)])
    assert "--report" in capsys.readouterr().err
    assert hub.commits() == [] and hub.created_repos() == []
