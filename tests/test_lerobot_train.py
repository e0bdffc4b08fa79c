"""The real `lerobot-train` entry point trains CoTinyVLA, reloads it with --policy.path and resumes it."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from tests.support.cli_runs import LEROBOT_TRAIN, local_training_args, logged, run_lerobot_train, tiny_policy_args


def test_policy_type_is_discovered_in_a_fresh_process():
    result = subprocess.run([LEROBOT_TRAIN, "--policy.type=cotinyvla", "--help"], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "--policy.frames_per_view" in result.stdout and "--policy.use_think" in result.stdout


def test_the_plugin_module_registers_every_processor_step_a_checkpoint_names():
    """LeRobot's plugin discovery imports only `lerobot_policy_cotinyvla`: loading a checkpoint's processors
    (before any policy class is built) must find our steps in LeRobot's registry."""
    probe = (
        "import lerobot_policy_cotinyvla\n"
        "from lerobot.processor import ProcessorStepRegistry\n"
        "print(sorted(n for n in ProcessorStepRegistry.list() if n.startswith('cotinyvla_')))"
    )
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-2000:]
    steps = ["cotinyvla_frame_history", "cotinyvla_instruction", "cotinyvla_resize_frames", "cotinyvla_vision_patches"]
    assert all(step in result.stdout for step in steps), result.stdout


@pytest.fixture(scope="module")
def trained(tmp_path_factory, tiny_backbone, dataset_root):
    work = tmp_path_factory.mktemp("train")
    output = run_lerobot_train(
        [
            "--policy.type=cotinyvla",
            f"--policy.backbone={tiny_backbone}",
            "--policy.device=cpu",
            "--policy.proprio_hidden_dim=32",
            "--policy.action_head_hidden_dim=32",
            "--steps=3",
            "--save_freq=3",
            f"--output_dir={work / 'run'}",
            *local_training_args(dataset_root),
        ],
        cwd=work,
    )
    return work, output


def test_training_steps_see_the_cot_labels(trained):
    _, output = trained
    logged(output, "action_l1", 3)
    assert all(tokens > 0 for tokens in logged(output, "reasoning_tokens", 3))


def test_checkpoint_holds_the_tokenizer_and_backbone_architecture(trained):
    work, _ = trained
    checkpoint = work / "run" / "checkpoints" / "last" / "pretrained_model"
    tokenizer = json.loads((checkpoint / "backbone" / "tokenizer.json").read_text())
    assert "<|think_start|>" in {token["content"] for token in tokenizer["added_tokens"]}
    assert json.loads((checkpoint / "backbone" / "config.json").read_text())["model_type"] == "qwen3_5"
    assert json.loads((checkpoint / "config.json").read_text())["type"] == "cotinyvla"


def test_checkpoint_trains_on_with_policy_path(trained, dataset_root, tmp_path):
    work, _ = trained
    checkpoint = work / "run" / "checkpoints" / "last" / "pretrained_model"
    output = run_lerobot_train(
        [
            f"--policy.path={checkpoint}",
            "--steps=2",
            "--save_freq=2",
            f"--output_dir={tmp_path / 'finetune'}",
            *local_training_args(dataset_root),
        ],
        cwd=tmp_path,
    )
    assert all(tokens > 0 for tokens in logged(output, "reasoning_tokens", 2))
    assert (tmp_path / "finetune" / "checkpoints" / "000002" / "pretrained_model" / "model.safetensors").is_file()


def test_resume_continues_from_the_last_step(trained):
    work, _ = trained
    config = work / "run" / "checkpoints" / "last" / "pretrained_model" / "train_config.json"
    output = run_lerobot_train([f"--config_path={config}", "--resume=true", "--steps=5"], cwd=work)
    steps = [int(s) for s in re.findall(r"step:(\d+) ", output)]
    assert steps == [4, 5]
    from lerobot_cotinyvla.policy.modeling_cotinyvla import CoTinyVLAPolicy

    resumed = CoTinyVLAPolicy.from_pretrained(work / "run" / "checkpoints" / "000005" / "pretrained_model")
    assert resumed.training_streams.step == 5  # 3 steps before the resume, 2 after: the draws continue
    assert all(tokens > 0 for tokens in logged(output, "reasoning_tokens", 2))


def test_bfloat16_training_keeps_float32_weights_that_every_step_moves(tmp_path, tiny_backbone, dataset_root):
    from safetensors.torch import load_file

    run_lerobot_train(
        [
            *tiny_policy_args(tiny_backbone),
            "--policy.dtype=bfloat16",
            "--accelerator.mixed_precision=bf16",  # Accelerate's bf16 autocast; the weights stay float32
            "--steps=4",
            "--save_freq=2",
            f"--output_dir={tmp_path / 'run'}",
            *local_training_args(dataset_root),
        ],
        cwd=tmp_path,
    )
    before, after = (
        load_file(tmp_path / "run" / "checkpoints" / step / "pretrained_model" / "model.safetensors")
        for step in ("000002", "000004")
    )
    backbone = [name for name in after if name.startswith("model.backbone.")]
    assert {after[name].dtype for name in backbone} == {torch.float32}
    changed = sum(int((after[name] != before[name]).sum()) for name in backbone)
    assert changed / sum(after[name].numel() for name in backbone) > 0.95  # bf16 storage moved ~15-30%
    train_config = tmp_path / "run" / "checkpoints" / "000004" / "pretrained_model" / "train_config.json"
    assert json.loads(train_config.read_text())["accelerator"]["mixed_precision"] == "bf16"  # what it computed in


def test_a_bfloat16_policy_without_bf16_mixed_precision_is_refused_naming_the_flag(
    tmp_path, tiny_backbone, dataset_root
):
    """LeRobot 0.7 no longer derives lerobot-train's mixed precision from `policy.dtype`."""
    env = dict(os.environ, HF_HUB_OFFLINE="1")
    args = [
        *tiny_policy_args(tiny_backbone),
        "--policy.dtype=bfloat16",
        "--steps=1",
        f"--output_dir={tmp_path / 'run'}",
    ]
    result = subprocess.run(
        [LEROBOT_TRAIN, *args, *local_training_args(dataset_root)],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
    )
    assert result.returncode != 0
    assert "pass --accelerator.mixed_precision=bf16 with --policy.dtype=bfloat16" in result.stdout + result.stderr


def train_args(tiny_backbone: Path, dataset_root: Path, output_dir: Path) -> list[str]:
    return [
        *tiny_policy_args(tiny_backbone),
        "--steps=8",
        "--save_freq=4",
        "--seed=3",
        f"--output_dir={output_dir}",
        *local_training_args(dataset_root),
    ]


def killed_after_step(args: list[str], step: int, cwd: Path) -> None:
    """Run lerobot-train and SIGKILL it as soon as it logs `step` (no clean shutdown, no final save)."""
    env = dict(os.environ, HF_HUB_OFFLINE="1")
    process = subprocess.Popen(
        [LEROBOT_TRAIN, *args], cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    lines = []
    for line in process.stdout:
        lines.append(line)
        if re.search(rf"step:{step} ", line):
            process.kill()
            break
    process.wait(timeout=60)
    assert process.returncode == -9, "".join(lines)[-4000:]


def test_resume_after_sigkill_reaches_the_parameters_of_an_uninterrupted_run(tmp_path, tiny_backbone, dataset_root):
    from safetensors.torch import load_file

    run_lerobot_train(train_args(tiny_backbone, dataset_root, tmp_path / "straight"), cwd=tmp_path)
    interrupted = train_args(tiny_backbone, dataset_root, tmp_path / "killed")
    killed_after_step(interrupted, step=6, cwd=tmp_path)
    checkpoints = tmp_path / "killed" / "checkpoints"
    assert sorted(p.name for p in checkpoints.iterdir() if p.name != "last") == ["000004"]  # killed mid-run
    config = checkpoints / "last" / "pretrained_model" / "train_config.json"
    output = run_lerobot_train([f"--config_path={config}", "--resume=true"], cwd=tmp_path)
    assert [int(s) for s in re.findall(r"step:(\d+) ", output)] == [5, 6, 7, 8]

    straight, resumed = (
        load_file(tmp_path / run_name / "checkpoints" / "000008" / "pretrained_model" / "model.safetensors")
        for run_name in ("straight", "killed")
    )
    assert straight.keys() == resumed.keys()
    # Same seed, CPU, same data order (LeRobot's sampler resumes at the step), the optimizer, scheduler
    # and RNG states and the paraphrase draws restored: the same arithmetic, so the same bits.
    differing = [name for name in straight if not torch.equal(straight[name], resumed[name])]
    assert differing == []


def test_lora_trains_adapters_and_heads_and_its_checkpoint_reloads(trained, dataset_root, tmp_path):
    from lerobot.configs import PreTrainedConfig
    from lerobot.datasets import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy
    from peft import PeftModel
    from safetensors.torch import load_file

    from lerobot_cotinyvla.policy.modeling_cotinyvla import FULLY_TRAINED_UNDER_PEFT

    work, _ = trained
    base = work / "run" / "checkpoints" / "last" / "pretrained_model"
    output = run_lerobot_train(
        [
            f"--policy.path={base}",
            "--peft.method_type=LORA",  # CoTinyVLA's default target modules: none named here
            "--peft.r=4",
            "--steps=3",
            "--save_freq=3",
            f"--output_dir={tmp_path / 'lora'}",
            *local_training_args(dataset_root),
        ],
        cwd=tmp_path,
    )
    learnable, total = (
        int(re.search(rf"{key}=(\d+)", output)[1]) for key in ("num_learnable_params", "num_total_params")
    )
    assert learnable < 0.2 * total, (learnable, total)

    adapter = tmp_path / "lora" / "checkpoints" / "000003" / "pretrained_model"
    saved = load_file(adapter / "adapter_model.safetensors")
    lora = {k: v for k, v in saved.items() if "lora_" in k}
    heads = {k: v for k, v in saved.items() if "lora_" not in k}
    assert any(".self_attn.q_proj." in k for k in lora) and any(".linear_attn.in_proj_qkv." in k for k in lora)
    assert not any(".visual." in k for k in lora)  # the vision encoder has no adapters
    assert {k.split(".")[3] for k in heads} == set(FULLY_TRAINED_UNDER_PEFT)  # and nothing else is saved
    assert any(bool(v.abs().sum() > 0) for k, v in lora.items() if "lora_B" in k)  # B starts at zero: moved

    base_weights = load_file(base / "model.safetensors")
    moved = {
        k.split(".")[3]
        for k, v in heads.items()
        if not torch.equal(v, base_weights[k.removeprefix("base_model.model.")])
    }
    assert moved == set(FULLY_TRAINED_UNDER_PEFT)  # each trained in full

    config = PreTrainedConfig.from_pretrained(adapter)
    config.pretrained_path = adapter
    reloaded = make_policy(config, ds_meta=LeRobotDatasetMetadata("local/cotinyvla_test", root=dataset_root))
    assert isinstance(reloaded, PeftModel)
    state = reloaded.state_dict()
    for key, value in saved.items():
        name = key.replace(".lora_A.weight", ".lora_A.default.weight").replace(
            ".lora_B.weight", ".lora_B.default.weight"
        )
        if "lora_" not in key:
            head, _, rest = name.removeprefix("base_model.model.model.").partition(".")
            name = f"base_model.model.model.{head}.modules_to_save.default.{rest}"
        torch.testing.assert_close(state[name], value, rtol=0, atol=0)


def test_a_resumed_lora_run_continues_its_own_paraphrase_draws(trained, dataset_root, tmp_path):
    from lerobot.configs import PreTrainedConfig
    from lerobot.datasets import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy

    work, _ = trained  # its base checkpoint was saved at step 3
    base = work / "run" / "checkpoints" / "last" / "pretrained_model"
    lora = [f"--policy.path={base}", "--peft.method_type=LORA", "--peft.r=4", "--save_freq=2"]
    run_lerobot_train(
        [*lora, "--steps=2", f"--output_dir={tmp_path / 'lora'}", *local_training_args(dataset_root)], cwd=tmp_path
    )
    config = tmp_path / "lora" / "checkpoints" / "last" / "pretrained_model" / "train_config.json"
    output = run_lerobot_train([f"--config_path={config}", "--resume=true", "--steps=4"], cwd=tmp_path)
    assert [int(s) for s in re.findall(r"step:(\d+) ", output)] == [3, 4]
    adapter = tmp_path / "lora" / "checkpoints" / "000004" / "pretrained_model"
    policy_config = PreTrainedConfig.from_pretrained(adapter)
    policy_config.pretrained_path = adapter
    policy = make_policy(policy_config, ds_meta=LeRobotDatasetMetadata("local/cotinyvla_test", root=dataset_root))
    assert policy.training_streams.step == 4  # the adapter's step, not its base checkpoint's 3
