"""Shared fixtures: a tiny Qwen3.5 backbone, small datasets and configs, all built locally."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest
import torch
from lerobot.configs import FeatureType, PolicyFeature

# Before the imports below: importing the policy imports MuJoCo, which picks its GL backend from MUJOCO_GL then.
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MUJOCO_GL", "egl")
# Tests and CI use the offline LIBERO assets from ../shared (never copied into the project).
_SHARED_ASSETS = Path(__file__).resolve().parents[2] / "shared" / "libero-assets"
if _SHARED_ASSETS.is_dir():
    os.environ.setdefault("COTINYVLA_LIBERO_ASSETS", str(_SHARED_ASSETS))

from lerobot_cotinyvla.policy.configuration_cotinyvla import CoTinyVLAConfig  # noqa: E402
from lerobot_cotinyvla.policy.modeling_cotinyvla import CoTinyVLAPolicy  # noqa: E402
from lerobot_cotinyvla.policy.processor_cotinyvla import make_cotinyvla_pre_post_processors  # noqa: E402
from lerobot_cotinyvla.policy.tiny_backbone import write_tiny_backbone  # noqa: E402
from tests.support.batches import policy_features  # noqa: E402
from tests.support.cli_runs import LEROBOT_TRAIN, run_offline, so101_training_args  # noqa: E402
from tests.support.closed_loop_training import TrainingInBackground  # noqa: E402
from tests.support.tiny_datasets import build_dataset, build_so101_dataset  # noqa: E402

# The default run's closed-loop test, whose recording and training run beside the tests before it.
TWO_TASK_TEST = "test_a_policy_trained_on_two_tasks_of_one_scene_does_what_each_instruction_says"


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """The two-task closed-loop test runs last, so that its training overlaps the rest of the run."""
    items.sort(key=lambda item: item.name == TWO_TASK_TEST)  # a stable sort: the others keep their order


@pytest.fixture(scope="session", autouse=True)
def two_task_training(request, tmp_path_factory):
    """The two-task test's recording and training (`closed_loop_training.TWO_TASKS`), started with the run's first
    test when that test is selected and LIBERO's assets are there; None otherwise. Its training takes one compute
    thread for minutes while most tests keep one of two cores busy, so starting it first takes most of its time
    off the run's."""
    selected = any(item.name == TWO_TASK_TEST for item in request.session.items)
    if not selected or "COTINYVLA_LIBERO_ASSETS" not in os.environ:
        yield None
        return
    out = tmp_path_factory.mktemp("two_task_training")
    training = TrainingInBackground(out, write_tiny_backbone(out / "backbone"))
    yield training
    training.stop()


@pytest.fixture(scope="session")
def tiny_backbone(tmp_path_factory) -> Path:
    return write_tiny_backbone(tmp_path_factory.mktemp("backbone") / "tiny-qwen3.5")


@pytest.fixture(scope="session")
def dataset_root(tmp_path_factory) -> Path:
    return build_dataset(tmp_path_factory.mktemp("data") / "cot_dataset")


@pytest.fixture(scope="session")
def so101_annotated(tmp_path_factory) -> Path:
    """The SO-101-shaped recording, annotated by `cotinyvla annotate ROOT` with no flags (the profile
    comes from its robot_type)."""
    root = build_so101_dataset(tmp_path_factory.mktemp("so101") / "so101")
    result = run_offline(str(Path(sys.executable).with_name("cotinyvla")), "annotate", root)
    assert result.returncode == 0, result.stderr[-3000:]
    return root


@pytest.fixture(scope="session")
def so101_trained(so101_annotated, tiny_backbone, tmp_path_factory) -> tuple[Path, str]:
    """`lerobot-train --policy.type=cotinyvla` on that recording, PLAN/THINK in the loss: the checkpoint the
    robot tests drive the simulated SO-101 with, and the run's output."""
    run = tmp_path_factory.mktemp("so101_train")
    result = run_offline(LEROBOT_TRAIN, *so101_training_args(so101_annotated, tiny_backbone, run / "run"), cwd=run)
    output = result.stdout + result.stderr
    assert result.returncode == 0, output[-4000:]
    return run / "run" / "checkpoints" / "last" / "pretrained_model", output


@pytest.fixture
def make_config(tiny_backbone):
    def make(**overrides) -> CoTinyVLAConfig:
        fields = dict(
            backbone=str(tiny_backbone),
            device="cpu",
            push_to_hub=False,
            input_features=policy_features(),
            output_features={"action": PolicyFeature(FeatureType.ACTION, (7,))},
            proprio_hidden_dim=32,
            action_head_hidden_dim=32,
            max_plan_tokens=12,
            max_think_tokens=12,
        )
        fields.update(overrides)
        return CoTinyVLAConfig(**fields)

    return make


@pytest.fixture
def stats() -> dict:
    return {
        "observation.state": {"mean": torch.zeros(8), "std": torch.ones(8)},
        "action": {"min": -torch.ones(7) * 0.5, "max": torch.ones(7) * 0.5},
    }


@pytest.fixture(scope="session")
def libero_policy(tiny_backbone, tmp_path_factory):
    """A tiny policy saved with its processors, the way lerobot-train leaves a checkpoint (96x96 frames)."""
    config = CoTinyVLAConfig(
        backbone=str(tiny_backbone),
        device="cpu",
        push_to_hub=False,
        input_features=policy_features(image_size=96),
        output_features={"action": PolicyFeature(FeatureType.ACTION, (7,))},
        proprio_hidden_dim=32,
        action_head_hidden_dim=32,
        max_plan_tokens=8,
        max_think_tokens=8,
    )
    stats = {
        "observation.state": {"mean": torch.zeros(8), "std": torch.ones(8)},
        "action": {"min": -torch.ones(7), "max": torch.ones(7)},
    }
    torch.manual_seed(0)
    policy = CoTinyVLAPolicy(config).eval()
    preprocessor, postprocessor = make_cotinyvla_pre_post_processors(config, stats)
    folder = tmp_path_factory.mktemp("libero") / "checkpoint"
    policy.save_pretrained(folder)
    preprocessor.save_pretrained(folder)
    postprocessor.save_pretrained(folder)
    return policy, preprocessor, postprocessor, folder
