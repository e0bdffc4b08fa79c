"""Hub publishing offline: the network is the only fake (`fake_hub.py`); uploads and downloads are real code."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from fake_hub import FakeHub
from helpers import env_observation, tiny_policy_args

from lerobot_cotinyvla.cli import main as cotinyvla
from lerobot_cotinyvla.policy.hub import model_card
from lerobot_cotinyvla.policy.modeling_cotinyvla import CoTinyVLAPolicy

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
        "--dataset.repo_id=local/cotinyvla_test",
        f"--dataset.root={dataset_root}",
        "--batch_size=2",
        "--num_workers=0",
        "--wandb.enable=false",
        "--steps=2",
        "--save_freq=2",
        f"--output_dir={work / 'run'}",
    ]
    env = dict(os.environ, HF_HUB_OFFLINE="1")
    script = Path(__file__).with_name("fake_hub.py")
    result = subprocess.run(
        [sys.executable, str(script), str(hub.cache), *args], cwd=work, env=env, capture_output=True, text=True
    )
    assert result.returncode == 0, (result.stdout + result.stderr)[-4000:]
    assert f"Model pushed to https://huggingface.co/{REPO_ID}" in result.stdout + result.stderr
    return hub, work / "run" / "checkpoints" / "last" / "pretrained_model"


def files_under(folder: Path) -> set[str]:
    return {p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file()}


def test_lerobot_train_pushes_every_file_the_checkpoint_has(pushed):
    hub, checkpoint = pushed
    on_hub = files_under(hub.snapshot(REPO_ID))
    # LeRobot's own push (*.safetensors, *.json, *.yaml, *.md) would leave this one out.
    assert "backbone/chat_template.jinja" in on_hub
    assert files_under(checkpoint) <= on_hub | {"README.md"}
    assert "README.md" in on_hub
    assert [commit["repo_id"] for commit in hub.commits()] == [REPO_ID] * 3  # policy, preprocessor, postprocessor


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


def test_the_model_card_describes_the_model_its_data_and_how_to_evaluate_it(pushed):
    hub, _ = pushed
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
    assert len(hub.commits()) == 1  # one commit: weights, processors, backbone files and card together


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
    assert hub.commits() == []
