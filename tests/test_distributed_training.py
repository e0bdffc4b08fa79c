"""Data-parallel training through LeRobot's documented launch (`torchrun ... lerobot-train`), here as two
CPU processes over gloo; `rank_probe.py` records each rank's steps. FSDP's wrap units through LeRobot's
own resolution of them."""

from __future__ import annotations

import hashlib
import json
import os
import socket
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

from lerobot_cotinyvla.policy.modeling_cotinyvla import CoTinyVLAPolicy
from tests.support import rank_probe
from tests.support.cli_runs import local_training_args, tiny_policy_args

TORCHRUN = str(Path(sys.executable).with_name("torchrun"))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_processes_keep_identical_parameters_draw_their_own_paraphrases_and_write_one_checkpoint(
    tmp_path, tiny_backbone, dataset_root
):
    probe = tmp_path / "probe"
    command = [
        TORCHRUN,  # with --policy.device=cpu, Accelerate picks gloo; LeRobot resolves the world of 2 to DDP
        "--nproc-per-node=2",
        f"--master-port={free_port()}",
        rank_probe.__file__,
        str(probe),
        *tiny_policy_args(tiny_backbone),
        *local_training_args(dataset_root),
        "--steps=3",
        "--save_freq=3",
        f"--output_dir={tmp_path / 'run'}",
    ]
    env = dict(os.environ, HF_HUB_OFFLINE="1", OMP_NUM_THREADS="1")
    result = subprocess.run(command, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    output = result.stdout + result.stderr
    assert result.returncode == 0, output[-4000:]
    assert "step:3 smpl:12 " in output  # 2 ranks x batch 2 per step: the effective batch is 4

    ranks = [[json.loads(line) for line in (probe / f"rank{r}.jsonl").read_text().splitlines()] for r in (0, 1)]
    assert [s["step"] for s in ranks[0]] == [s["step"] for s in ranks[1]] == [1, 2, 3]
    for step0, step1 in zip(*ranks, strict=True):
        assert step0["params"] == step1["params"]  # bit-identical after every optimizer step
        assert {d["rank_seen"] for d in step0["draws"]} == {0} and {d["rank_seen"] for d in step1["draws"]} == {1}
        assert not {d["sample"] for d in step0["draws"]} & {d["sample"] for d in step1["draws"]}
    assert len({s["params"] for s in ranks[0]}) == 3  # and they did move

    checkpoints = sorted(p.name for p in (tmp_path / "run" / "checkpoints").iterdir() if p.name != "last")
    assert checkpoints == ["000003"]
    saved = CoTinyVLAPolicy.from_pretrained(tmp_path / "run" / "checkpoints" / "000003" / "pretrained_model")
    digest = hashlib.sha256()
    for _, parameter in sorted(saved.named_parameters()):
        digest.update(parameter.detach().contiguous().numpy().tobytes())
    assert digest.hexdigest() == ranks[0][-1]["params"]


def test_fsdp_wraps_each_decoder_layer_and_vision_block(make_config, stats):
    """`--parallelism.dp_shard=N`: LeRobot's FSDP2 plugin (`--accelerator.fsdp.*` defaults) takes the policy's
    wrap units right before `accelerator.prepare` (`set_fsdp_wrap_modules`), and Accelerate's auto wrap then
    makes one unit per Qwen3.5 decoder layer and vision block. (FSDP needs GPUs: lerobot-train on the CPU
    runs data parallelism instead.)"""
    from accelerate.utils.fsdp_utils import fsdp2_prepare_auto_wrap_policy
    from lerobot.configs.accelerator import FSDPConfig
    from lerobot.distributed import set_fsdp_wrap_modules

    policy = CoTinyVLAPolicy(make_config())
    plugin = FSDPConfig().build_plugin()
    set_fsdp_wrap_modules(SimpleNamespace(state=SimpleNamespace(fsdp_plugin=plugin)), policy)
    wraps = fsdp2_prepare_auto_wrap_policy(plugin, policy)
    wrapped = [name for name, module in policy.named_modules() if wraps(module)]
    backbone = policy.model.backbone
    text_layers = len(backbone.model.language_model.layers)
    vision_blocks = len(backbone.model.visual.blocks)
    assert len(wrapped) == text_layers + vision_blocks
    assert all(".language_model.layers." in name or ".visual.blocks." in name for name in wrapped)
