"""Bad input fails early with a message that names the field and what was expected."""

import json
import re
from pathlib import Path

import pytest
import torch

from lerobot_cotinyvla.policy.modeling_cotinyvla import CoTinyVLAPolicy, check_dataset_fits
from lerobot_cotinyvla.policy.processor_cotinyvla import make_cotinyvla_pre_post_processors
from tests.support.batches import THIRD, env_observation, policy_features, raw_training_batch, training_batch


def test_missing_camera_in_the_features_mentions_rename_map(make_config):
    config = make_config(input_features=policy_features(cameras=(THIRD, "observation.images.wrist")))
    with pytest.raises(ValueError, match=r"observation.images.image2.*--rename_map"):
        config.validate_features()


def test_missing_camera_in_the_batch_mentions_rename_map(make_config, stats):
    preprocessor, _ = make_cotinyvla_pre_post_processors(make_config(), stats)
    observation = env_observation()
    observation["observation.images.wrist"] = observation.pop("observation.images.image2")
    with pytest.raises(ValueError, match=r"missing camera\(s\) \['observation.images.image2'\].*--rename_map"):
        preprocessor(observation)


def test_wrong_state_size_is_named(make_config):
    with pytest.raises(ValueError, match=r"observation.state: expected shape \(8,\).*state_dim=8.*got \(7,\)"):
        make_config(state_dim=8, input_features=policy_features(state_dim=7)).validate_features()


def test_wrong_action_size_is_named(make_config):
    from lerobot.configs import FeatureType, PolicyFeature

    config = make_config(action_dim=7, output_features={"action": PolicyFeature(FeatureType.ACTION, (6,))})
    with pytest.raises(ValueError, match=r"action: expected shape \(7,\).*got \(6,\)"):
        config.validate_features()


def test_nan_in_state_is_rejected(make_config, stats):
    preprocessor, _ = make_cotinyvla_pre_post_processors(make_config(), stats)
    observation = env_observation()
    observation["observation.state"][0, 3] = float("nan")
    with pytest.raises(ValueError, match="observation.state: contains NaN"):
        preprocessor(observation)


def test_empty_instruction_is_rejected(make_config, stats):
    preprocessor, _ = make_cotinyvla_pre_post_processors(make_config(), stats)
    with pytest.raises(ValueError, match="task: sample 0 has an empty instruction"):
        preprocessor(env_observation(task="   "))


def test_cot_rows_missing_while_plan_is_on(make_config, stats):
    config = make_config()
    policy = CoTinyVLAPolicy(config)
    preprocessor, _ = make_cotinyvla_pre_post_processors(config, stats)
    raw = raw_training_batch()
    del raw["language_persistent"]  # the batch of a dataset without CoT columns
    with pytest.raises(
        ValueError, match="use_plan=True / use_think=True but the batch has no 'language_persistent' rows"
    ):
        policy.forward(preprocessor(raw))


def test_dataset_without_cot_columns_is_rejected_before_training(make_config, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    from tests.support.tiny_datasets import build_dataset

    root = build_dataset(tmp_path / "plain", episodes=1, frames=4, with_cot=False)
    meta = LeRobotDatasetMetadata("local/cotinyvla_test", root=root)
    with pytest.raises(ValueError, match="no CoT columns.*cotinyvla annotate.*--policy.use_plan=false"):
        check_dataset_fits(make_config(), meta)
    check_dataset_fits(make_config(use_plan=False, use_think=False), meta)


def test_backbone_folder_that_is_not_qwen3_5(tmp_path, tiny_backbone, make_config):
    import shutil

    folder = tmp_path / "not-qwen"
    shutil.copytree(tiny_backbone, folder)
    config = json.loads((folder / "config.json").read_text())
    config["model_type"] = "llama"
    (folder / "config.json").write_text(json.dumps(config))
    with pytest.raises(ValueError, match="is a 'llama' model; CoTinyVLA needs a Qwen3.5"):
        CoTinyVLAPolicy(make_config(backbone=str(folder)))


def test_backbone_folder_without_config(tmp_path):
    from lerobot_cotinyvla.policy.backbone import check_is_qwen3_5

    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="folder without config.json; expected a Qwen3.5 checkpoint"):
        check_is_qwen3_5(str(tmp_path / "empty"))


def test_unknown_view_choice(make_config):
    with pytest.raises(ValueError, match=r"views: expected one of \('both', 'third', 'wrist'\)"):
        make_config(views="left")


def test_wrong_history_length_from_the_dataset(make_config, stats):
    preprocessor, _ = make_cotinyvla_pre_post_processors(make_config(), stats)
    with pytest.raises(ValueError, match="expected a history of 8 frames.*got 4"):
        preprocessor(raw_training_batch(frames=4))
    assert torch.is_tensor(preprocessor(raw_training_batch())["observation.cotinyvla.pixel_values"])


def test_unknown_intervention_lists_the_choices(make_config):
    with pytest.raises(ValueError, match=r"(?s)test_time_intervention: unknown 'blur'.*occlude_wrist"):
        make_config(test_time_intervention="blur")


def test_given_plan_without_its_text(make_config):
    with pytest.raises(ValueError, match=r"given_plan needs the PLAN text in --policy.intervention_text"):
        make_config(test_time_intervention="given_plan")


def test_paraphrase_of_an_instruction_outside_the_lexicon(make_config, stats):
    config = make_config(test_time_intervention="paraphrase")
    policy = CoTinyVLAPolicy(config).eval()
    preprocessor, _ = make_cotinyvla_pre_post_processors(config, stats)
    with pytest.raises(ValueError, match=r"no paraphrase of 'juggle three oranges'.*--policy.intervention_text"):
        policy.select_action(preprocessor(env_observation(task="juggle three oranges")))


def test_a_checkpoint_missing_a_tensor_or_holding_a_stray_one_is_refused_naming_both(tmp_path):
    import shutil

    from safetensors.torch import load_file, save_file

    checkpoint = shutil.copytree(Path(__file__).parent / "data" / "checkpoint_v0_1_flat_layout", tmp_path / "ckpt")
    tensors = load_file(checkpoint / "model.safetensors")
    removed = next(name for name in tensors if "layers.0.mlp.down_proj" in name)
    del tensors[removed]
    tensors["model.stray_weight"] = torch.zeros(1)
    save_file(tensors, checkpoint / "model.safetensors", metadata={"format": "pt"})
    with pytest.raises(RuntimeError, match=rf"Missing key.*{re.escape(removed)}(.|\n)*Unexpected key.*stray_weight"):
        CoTinyVLAPolicy.from_pretrained(checkpoint)


def test_a_paraphrase_probability_without_paraphrases_to_swap_in_is_refused(make_config, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    from tests.support.tiny_datasets import build_dataset

    plain = LeRobotDatasetMetadata(
        "local/cotinyvla_test", root=build_dataset(tmp_path / "plain", frames=4, with_cot=False)
    )
    no_cot = dict(use_plan=False, use_think=False)
    with pytest.raises(
        ValueError, match=r"paraphrase_prob=0.8 but .* no paraphrase \('task_aug'\) rows.*cotinyvla annotate"
    ):
        CoTinyVLAPolicy(make_config(**no_cot), dataset_meta=plain)
    CoTinyVLAPolicy(make_config(**no_cot, paraphrase_prob=0.0), dataset_meta=plain)


def test_the_no_cot_ablation_swaps_in_the_datasets_paraphrases(make_config, stats, dataset_root):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    config = make_config(use_plan=False, use_think=False, paraphrase_prob=1.0)
    policy = CoTinyVLAPolicy(config, dataset_meta=LeRobotDatasetMetadata("local/cotinyvla_test", root=dataset_root))
    preprocessor, _ = make_cotinyvla_pre_post_processors(config, stats)
    inputs, _ = policy.training_streams.build(training_batch(preprocessor, raw_training_batch(batch_size=1)))
    text = policy.model.layout.tokenizer.decode(inputs.input_ids[0])
    assert "Instruction: could you " in text or "Instruction: please " in text


@pytest.mark.parametrize(
    ("frame", "message"),
    [
        (
            lambda f: (f * 255).to(torch.uint8),
            r"observation.images.image: expected float frames in \[0, 1\].* got dtype torch.uint8"
            r" with values in \[\d+, 2\d\d\]",
        ),
        (
            lambda f: f * 255,
            r"observation.images.image: .* got dtype torch.float32 with values in \[\d.*, 2\d\d.*\].*divide by 255",
        ),
    ],
    ids=["uint8", "float_0_255"],
)
def test_frames_outside_lerobots_image_convention_are_refused(make_config, stats, frame, message):
    """A 0-255 frame was clamped to an all-white image before; now it is refused, naming key and range."""
    preprocessor, _ = make_cotinyvla_pre_post_processors(make_config(), stats)
    observation = env_observation()
    preprocessor(dict(observation))  # LeRobot's convention, float in [0, 1], passes
    observation[THIRD] = frame(observation[THIRD])
    with pytest.raises(ValueError, match=message):
        preprocessor(observation)


@pytest.mark.parametrize(
    ("feature_type", "mode", "supported"),
    [("ACTION", "MEAN_STD", "MIN_MAX"), ("VISUAL", "MEAN_STD", "IDENTITY"), ("ACTION", None, "MIN_MAX")],
)
def test_normalisation_modes_the_model_would_undo_are_refused(make_config, feature_type, mode, supported):
    """A MEAN_STD action would be clipped at one sigma by the [-1, 1] clamp; MEAN_STD frames are clamped back."""
    from lerobot.configs import NormalizationMode

    mapping = dict(make_config().normalization_mapping)
    if mode is None:
        del mapping[feature_type]
    else:
        mapping[feature_type] = NormalizationMode(mode)
    with pytest.raises(ValueError, match=rf"normalization_mapping\['{feature_type}'\]: .*only {supported} .*got "):
        make_config(normalization_mapping=mapping)
    mapping["STATE"] = NormalizationMode.MIN_MAX  # the state feeds an MLP: any mode
    mapping[feature_type] = NormalizationMode(supported)
    assert make_config(normalization_mapping=mapping).normalization_mapping["STATE"] is NormalizationMode.MIN_MAX


@pytest.mark.parametrize(
    ("dtype", "autocast", "message"),
    [
        ("bfloat16", False, r"computes in bfloat16 but this training step runs in float32;.*mixed_precision=bf16"),
        ("float32", True, r"computes in float32 but .* in bfloat16 \(autocast\);.*mixed_precision=no"),
    ],
    ids=["bf16_policy_without_autocast", "fp32_policy_under_bf16_autocast"],
)
def test_a_training_step_in_another_dtype_than_the_policys_names_the_mixed_precision_flag(
    make_config, stats, dataset_root, dtype, autocast, message
):
    """LeRobot 0.7 sets lerobot-train's autocast from `--accelerator.mixed_precision` only: a bfloat16 policy
    (float32 master weights) trained without it would compute in float32 unnoticed."""
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    config = make_config(dtype=dtype, paraphrase_prob=0.0)
    policy = CoTinyVLAPolicy(config, dataset_meta=LeRobotDatasetMetadata("local/cotinyvla_test", root=dataset_root))
    preprocessor, _ = make_cotinyvla_pre_post_processors(config, stats)
    batch = training_batch(preprocessor, raw_training_batch(batch_size=1))
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast), pytest.raises(ValueError, match=message):
        policy.forward(batch)
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=not autocast):
        policy.forward(batch)  # in the policy's dtype the step runs
