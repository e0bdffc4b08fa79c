"""Forward, loss masks, ablation switches, actions and checkpoints of the tiny CoTinyVLA."""

from dataclasses import asdict

import pytest
import torch
from lerobot.optim import AdamWConfig

from lerobot_cotinyvla.policy.modeling_cotinyvla import CoTinyVLAPolicy
from lerobot_cotinyvla.policy.processor_cotinyvla import make_cotinyvla_pre_post_processors
from lerobot_cotinyvla.policy.scheduler import WarmupRatioSchedulerConfig
from lerobot_cotinyvla.reasoning import GripperState
from tests.support.batches import THIRD, WRIST, env_observation, policy_features, raw_training_batch, training_batch
from tests.support.cot_labels import PLAN, think_text


def build(make_config, stats, **overrides):
    torch.manual_seed(0)
    config = make_config(**overrides)
    policy = CoTinyVLAPolicy(config)
    preprocessor, postprocessor = make_cotinyvla_pre_post_processors(config, stats)
    return policy, preprocessor, postprocessor


def test_forward_and_backward_reach_backbone_and_heads(make_config, stats):
    policy, pre, _ = build(make_config, stats)
    loss, info = policy.forward(training_batch(pre, raw_training_batch()))
    loss.backward()
    assert torch.isfinite(loss)
    assert info["reasoning_tokens"] > 0
    assert policy.model.backbone.model.visual.patch_embed.proj.weight.grad.abs().sum() > 0
    assert policy.model.proprio_projector[0].weight.grad.abs().sum() > 0
    assert policy.model.reasoning_rows.embeddings.grad.abs().sum() > 0
    expected = policy.config.action_loss_weight * info["action_l1"] + 0.1 * info["reasoning_ce"]
    assert loss.item() == pytest.approx(expected, rel=1e-5)


def test_reasoning_targets_are_the_span_contents_and_closing_delimiters(make_config, stats):
    policy, pre, _ = build(make_config, stats, paraphrase_prob=0.0)
    batch = training_batch(pre, raw_training_batch(batch_size=1))
    inputs, targets = policy.training_streams.build(batch)
    layout = policy.model.layout
    plan_text = "\n".join(f"{i}. {goal}" for i, goal in enumerate(PLAN, start=1))
    expected = len(layout.text(plan_text).ids) + len(layout.text(think_text()).ids) + 2
    assert int(targets.sum()) == expected
    target_ids = inputs.input_ids[targets].tolist()
    assert layout.plan_end_id in target_ids and layout.think_end_id in target_ids
    assert layout.plan_start_id not in target_ids and layout.query_id not in target_ids
    assert layout.image_id not in target_ids


def test_lm_loss_depends_on_the_cot_text(make_config, stats):
    """The reasoning CE is taken on the THINK's tokens: another THINK, another CE. (The action query comes after
    the THINK and attends to it, so the action L1 is no constant of the text either.)"""
    policy, pre, _ = build(make_config, stats, paraphrase_prob=0.0)
    policy.eval()
    _, first = policy.forward(training_batch(pre, raw_training_batch(think=think_text(2))))
    _, second = policy.forward(training_batch(pre, raw_training_batch(think=think_text(4, GripperState.OPEN))))
    assert first["reasoning_ce"] != pytest.approx(second["reasoning_ce"], rel=1e-4)


def test_padded_actions_do_not_enter_the_action_loss(make_config, stats):
    policy, pre, _ = build(make_config, stats)
    policy.eval()
    raw = raw_training_batch(batch_size=1)
    raw["action_is_pad"][:, 5:] = True
    _, reference = policy.forward(training_batch(pre, raw))
    raw["action"][:, 5:] = 0.4
    _, changed_padding = policy.forward(training_batch(pre, raw))
    raw["action"][:, 0] = -0.4
    _, changed_real = policy.forward(training_batch(pre, raw))
    assert changed_padding["action_l1"] == pytest.approx(reference["action_l1"], rel=1e-6)
    assert changed_real["action_l1"] != pytest.approx(reference["action_l1"], rel=1e-6)


def stream_of(make_config, stats, **overrides):
    policy, pre, _ = build(make_config, stats, paraphrase_prob=0.0, **overrides)
    frames = overrides.get("frames_per_view", 8)
    batch = training_batch(pre, raw_training_batch(batch_size=1, frames=frames))
    inputs, _ = policy.training_streams.build(batch)
    text = policy.model.layout.tokenizer.decode(inputs.input_ids[0])
    return policy, inputs, text


def test_both_views_interleave_third_and_wrist_frames_by_time(make_config, stats):
    policy, inputs, text = stream_of(make_config, stats)
    assert inputs.image_grid_thw.shape[0] == 16
    markers = [m for m in ("[Third frame 1]", "[Wrist frame 1]", "[Third frame 2]", "[Wrist frame 8]")]
    positions = [text.index(m) for m in markers]
    assert positions == sorted(positions)
    assert text.index("<|plan_end|>") < positions[0] < text.index("<|proprio|>") < text.index("<|think_start|>")


@pytest.mark.parametrize(
    ("overrides", "images", "present", "absent"),
    [
        ({"views": "third", "input_features": None}, 8, "[Third frame 8]", "[Wrist frame"),
        ({"views": "wrist", "input_features": None}, 8, "[Wrist frame 8]", "[Third frame"),
        ({"frames_per_view": 4}, 8, "[Wrist frame 4]", "[Third frame 5]"),
        ({"frames_per_view": 1}, 2, "[Wrist frame 1]", "[Third frame 2]"),
        ({"use_plan": False}, 16, "<|think_start|>", "<|plan_start|>"),
        ({"use_think": False}, 16, "<|plan_start|>", "<|think_start|>"),
    ],
)
def test_ablation_switches_change_the_stream(make_config, stats, overrides, images, present, absent):
    if overrides.get("input_features", 1) is None:
        camera = THIRD if overrides["views"] == "third" else WRIST
        overrides = dict(overrides, input_features=policy_features(cameras=(camera,)))
    policy, inputs, text = stream_of(make_config, stats, **overrides)
    assert inputs.image_grid_thw.shape[0] == images
    assert present in text and absent not in text


def test_paraphrase_probability_swaps_the_instruction(make_config, stats):
    policy, pre, _ = build(make_config, stats, paraphrase_prob=1.0)
    inputs, _ = policy.training_streams.build(training_batch(pre, raw_training_batch(batch_size=1)))
    assert "could you pick up the bowl?" in policy.model.layout.tokenizer.decode(inputs.input_ids[0])
    policy, pre, _ = build(make_config, stats, paraphrase_prob=0.0)
    inputs, _ = policy.training_streams.build(training_batch(pre, raw_training_batch(batch_size=1)))
    assert "Instruction: pick up the bowl\n" in policy.model.layout.tokenizer.decode(inputs.input_ids[0])


def test_paraphrase_draws_depend_on_the_sample_the_step_and_the_rank(make_config, stats):
    policy, _, _ = build(make_config, stats, paraphrase_prob=0.8)
    streams = policy.training_streams
    paraphrases = [f"paraphrase {k}" for k in range(20)]

    def draws(step: int, rank: int) -> list[str]:
        streams.step = step
        return [streams.instruction("task", paraphrases, index, rank) for index in range(200)]

    first = draws(step=3, rank=0)
    assert first == draws(step=3, rank=0)  # a pure function: a resumed run redraws exactly this
    assert 0.7 < sum(d != "task" for d in first) / len(first) < 0.9
    assert len(set(first)) > 10
    for other in (draws(step=4, rank=0), draws(step=3, rank=1)):
        assert sum(a != b for a, b in zip(first, other, strict=True)) > 50


def test_a_checkpoint_of_a_training_run_restores_the_step_of_its_paraphrase_draws(make_config, stats, tmp_path):
    """lerobot-train calls `update` after every optimizer step and writes its checkpoints with LeRobot's
    `save_checkpoint`, the loop's step in `training_state/`: the policy loaded from one draws the run's next
    paraphrases, not a fresh policy's."""
    from lerobot.common.train_utils import get_step_checkpoint_dir, save_checkpoint
    from lerobot.configs.default import DatasetConfig
    from lerobot.configs.train import TrainPipelineConfig

    policy, _, _ = build(make_config, stats, paraphrase_prob=0.8)
    run = TrainPipelineConfig(dataset=DatasetConfig(repo_id="local/cotinyvla_test"), policy=policy.config, steps=5)
    optimizer = policy.config.get_optimizer_preset().build(policy.get_optim_params())
    for _ in range(run.steps):
        policy.update()
    checkpoint = get_step_checkpoint_dir(tmp_path, run.steps, run.steps)
    save_checkpoint(checkpoint, run.steps, run, policy, optimizer)
    restored = CoTinyVLAPolicy.from_pretrained(checkpoint / "pretrained_model")
    fresh, _, _ = build(make_config, stats, paraphrase_prob=0.8)

    def draws(loaded: CoTinyVLAPolicy) -> list[str]:
        paraphrases = [f"paraphrase {k}" for k in range(20)]
        return [loaded.training_streams.instruction("task", paraphrases, index, rank=0) for index in range(50)]

    restored_step, trained_step = restored.training_streams.step, policy.training_streams.step
    assert restored_step == trained_step == run.steps
    assert draws(restored) == draws(policy) != draws(fresh)


def test_an_observation_asked_for_twice_joins_the_frame_history_once(make_config, stats):
    policy, pre, _ = build(make_config, stats)
    observation = pre(env_observation(seed=1))
    first = policy.predict_action_chunk(observation)
    second = policy.predict_action_chunk(observation)
    assert policy.engine.episodes[0].step == 0
    torch.testing.assert_close(second, first)
    policy.select_action(observation)  # the same observation once more: still step 0
    assert policy.engine.episodes[0].step == 0
    policy.select_action(observation)  # a new step that looks the same (a still scene) is a new step
    policy.select_action(pre(env_observation(seed=2)))
    assert policy.engine.episodes[0].step == 2


def test_the_stream_is_not_a_chat_turn_but_a_0_1_checkpoint_keeps_its_open_user_turn(make_config, stats, tmp_path):
    import json
    import shutil
    from pathlib import Path

    policy, pre, _ = build(make_config, stats, paraphrase_prob=0.0)
    inputs, _ = policy.training_streams.build(training_batch(pre, raw_training_batch(batch_size=1)))
    assert policy.model.layout.tokenizer.decode(inputs.input_ids[0]).startswith("Instruction: pick up the bowl\n")
    policy.save_pretrained(tmp_path / "new")
    assert not CoTinyVLAPolicy.from_pretrained(tmp_path / "new").model.layout.opens_user_turn

    old = shutil.copytree(Path(__file__).parent / "data" / "checkpoint_v0_1_flat_layout", tmp_path / "old")
    assert "prompt_opens_user_turn" not in json.loads((old / "config.json").read_text())
    layout = CoTinyVLAPolicy.from_pretrained(old).model.layout
    assert layout.tokenizer.decode(layout.episode_prefix("pick up the bowl").ids).startswith("<|im_start|>user\n")


@pytest.mark.parametrize("bias", [5.0, -5.0])
def test_a_head_output_beyond_the_range_executes_the_datasets_bound(make_config, stats, bias):
    """The head's raw output is clamped to [-1, 1] normalised and un-normalised by the dataset's min/max:
    an output far past either end executes exactly the recorded maximum (0.5) or minimum (-0.5)."""
    policy, pre, post = build(make_config, stats)
    with torch.no_grad():
        policy.model.action_head[-1].weight.zero_()
        policy.model.action_head[-1].bias.fill_(bias)
    action = post(policy.select_action(pre(env_observation())))
    assert action.shape == (1, 7)
    torch.testing.assert_close(action, torch.full((1, 7), 0.5 if bias > 0 else -0.5))


def test_the_linear_head_fits_actions_at_the_ends_of_the_range_where_tanh_lags(make_config, stats):
    """An expert's gripper command is always -1 or +1 after min/max normalisation, and saturated position
    commands sit there too: tanh reaches them only as its pre-activation runs off, with vanishing gradient."""
    generator = torch.Generator().manual_seed(0)
    hidden_size = build(make_config, stats)[0].model.backbone.config.get_text_config().hidden_size
    query = torch.randn(16, hidden_size, generator=generator)
    targets = torch.randint(0, 2, (16, 8, 7), generator=generator).float() * 2 - 1
    final_l1 = {}
    for output in ("linear", "tanh"):
        model = build(make_config, stats, action_head_output=output)[0].model
        optimizer = torch.optim.Adam(model.action_head.parameters(), lr=1e-3)
        for _ in range(300):  # measured: linear 0.15 -> 0.006, tanh 0.11 -> 0.037; at 1000 steps 0.002 vs 0.021
            loss = (model.action_chunk(query) - targets).abs().mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        final_l1[output] = loss.item()
    assert final_l1["linear"] < 0.015 < final_l1["tanh"], final_l1


def test_a_chunk_serves_eight_steps_and_the_plan_is_generated_once(make_config, stats):
    policy, pre, _ = build(make_config, stats)
    for step in range(9):
        policy.select_action(pre(env_observation(seed=step)))
    chunks = policy.chunk_records[0]
    assert len(chunks) == 2
    assert chunks[0].initial and not chunks[1].initial
    assert chunks[0].plan == chunks[1].plan
    plan_ids = policy.engine.episodes[0].plan_ids
    assert chunks[0].generated_tokens == len(plan_ids) + len(chunks[0].think_ids)
    assert chunks[1].generated_tokens == len(chunks[1].think_ids)  # no PLAN tokens: it is not regenerated
    policy.reset()
    assert policy.chunk_records == []


def test_save_and_load_give_identical_actions(make_config, stats, tmp_path):
    policy, pre, _ = build(make_config, stats)
    observation = pre(env_observation())
    expected = policy.predict_action_chunk(observation)
    policy.save_pretrained(tmp_path / "checkpoint")
    assert (tmp_path / "checkpoint" / "backbone" / "tokenizer.json").is_file()
    loaded = CoTinyVLAPolicy.from_pretrained(tmp_path / "checkpoint")
    torch.testing.assert_close(loaded.predict_action_chunk(observation), expected)


def test_optimizer_groups_use_the_papers_two_learning_rates(make_config, stats):
    policy, _, _ = build(make_config, stats)
    optimizer = policy.config.get_optimizer_preset().build(policy.get_optim_params())
    rate_of = {id(p): group["lr"] for group in optimizer.param_groups for p in group["params"]}
    assert rate_of[id(policy.model.reasoning_rows.embeddings)] == 1e-4
    assert rate_of[id(policy.model.action_head[0].weight)] == 1e-4
    assert rate_of[id(policy.model.backbone.get_input_embeddings().weight)] == 2e-5
    trainable = [p for p in policy.parameters() if p.requires_grad]
    assert len(rate_of) == len(trainable)  # every trainable parameter in exactly one group


def test_weight_decay_skips_biases_norms_and_embeddings(make_config, stats):
    policy, _, _ = build(make_config, stats)
    optimizer = policy.config.get_optimizer_preset().build(policy.get_optim_params())
    decay_of = {id(p): group["weight_decay"] for group in optimizer.param_groups for p in group["params"]}
    model = policy.model
    text = model.backbone.model.language_model
    for undecayed in (
        model.reasoning_rows.embeddings,
        text.embed_tokens.weight,  # tied to the output layer
        text.norm.weight,
        text.layers[0].input_layernorm.weight,
        text.layers[0].linear_attn.A_log,
        model.backbone.model.visual.blocks[0].attn.qkv.bias,
        model.action_head[0].bias,
    ):
        assert decay_of[id(undecayed)] == 0.0
    for decayed in (
        text.layers[0].mlp.down_proj.weight,
        model.action_head[0].weight,
        model.proprio_projector[0].weight,
    ):
        assert decay_of[id(decayed)] == 0.01


def test_scheduler_warms_up_linearly_over_three_percent_of_the_steps():
    parameter = torch.nn.Parameter(torch.zeros(1))
    optimizer = torch.optim.AdamW([parameter], lr=1.0)
    scheduler = WarmupRatioSchedulerConfig(warmup_ratio=0.03).build(optimizer, num_training_steps=1000)
    rates = []
    for _ in range(40):
        rates.append(optimizer.param_groups[0]["lr"])
        optimizer.step()
        scheduler.step()
    assert rates[0] == 0.0  # transformers' warmup starts from zero
    assert rates[15] == pytest.approx(0.5)
    assert rates[29] < 1.0 and rates[30:] == [1.0] * 10


def test_the_cosine_decay_falls_from_the_full_rate_after_warmup_to_zero_at_the_last_step(make_config):
    parameter = torch.nn.Parameter(torch.zeros(1))
    optimizer = torch.optim.AdamW([parameter], lr=1.0)
    preset = make_config(scheduler_decay="cosine").get_scheduler_preset()
    scheduler = preset.build(optimizer, num_training_steps=100)
    rates = []
    for _ in range(100):
        rates.append(optimizer.param_groups[0]["lr"])
        optimizer.step()
        scheduler.step()
    assert rates[3] == 1.0 and rates[51] == pytest.approx(0.5, abs=0.02) and rates[99] < 0.01
    assert rates[3:] == sorted(rates[3:], reverse=True)
    with pytest.raises(ValueError, match="scheduler_decay: expected one of"):
        make_config(scheduler_decay="linear")


def test_freezing_the_vision_encoder_leaves_it_out_of_the_optimizer(make_config, stats):
    policy, _, _ = build(make_config, stats, freeze_vision_encoder=True)
    trained = {id(p) for group in policy.get_optim_params() for p in group["params"]}
    assert all(id(p) not in trained for p in policy.model.backbone.model.visual.parameters())


def test_a_checkpoint_loads_without_its_base_backbone(make_config, stats, tmp_path):
    import json

    policy, pre, _ = build(make_config, stats)
    observation = pre(env_observation())
    expected = policy.predict_action_chunk(observation)
    policy.save_pretrained(tmp_path / "checkpoint")
    config_file = tmp_path / "checkpoint" / "config.json"
    config = json.loads(config_file.read_text())
    config["backbone"] = str(tmp_path / "gone")  # the base model is not needed (nor fetched) any more
    config_file.write_text(json.dumps(config))
    loaded = CoTinyVLAPolicy.from_pretrained(tmp_path / "checkpoint")
    torch.testing.assert_close(loaded.predict_action_chunk(observation), expected)


def test_bfloat16_training_keeps_float32_masters_that_every_step_moves(make_config, stats, dataset_root):
    """At the paper's 2e-5, bf16-stored weights mostly do not move (29.9% of the backbone's elements in
    ten steps); float32 masters under bf16 autocast all do, and both loss parts fall. (On the CPU, bf16
    autocast is far slower than float32 for the tiny model: hence four steps.)"""
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    torch.manual_seed(0)
    config = make_config(dtype="bfloat16", paraphrase_prob=0.0, image_size=64)
    policy = CoTinyVLAPolicy(config, dataset_meta=LeRobotDatasetMetadata("local/cotinyvla_test", root=dataset_root))
    assert {p.dtype for p in policy.model.parameters()} == {torch.float32}
    pre, _ = make_cotinyvla_pre_post_processors(config, stats)
    batch = training_batch(pre, raw_training_batch(batch_size=2))
    optimizer = config.get_optimizer_preset().build(policy.get_optim_params())
    initial = {name: p.detach().clone() for name, p in policy.model.backbone.named_parameters()}
    policy.train()
    losses = []
    for _ in range(4):
        with torch.autocast("cpu", dtype=torch.bfloat16):
            loss, info = policy.forward(batch)
        loss.backward()
        optimizer.step()
        optimizer.zero_grad()
        losses.append((info["action_l1"], info["reasoning_ce"]))
    changed = sum(int((p.detach() != initial[name]).sum()) for name, p in policy.model.backbone.named_parameters())
    assert changed / sum(p.numel() for p in initial.values()) > 0.95
    assert losses[-1][0] < losses[0][0] and losses[-1][1] < losses[0][1]


def test_a_policy_built_for_inference_stores_its_weights_in_bfloat16(make_config, stats):
    policy, pre, _ = build(make_config, stats, dtype="bfloat16")
    assert (
        policy.model.backbone.dtype == torch.bfloat16 and policy.model.reasoning_rows.embeddings.dtype == torch.bfloat16
    )
    assert policy.predict_action_chunk(pre(env_observation())).shape == (1, 8, 7)


def test_lora_adapters_train_at_the_head_rate_and_the_base_stays_out_of_the_optimizer(make_config, stats):
    policy, _, _ = build(make_config, stats)
    policy.config.pretrained_path = "a-cotinyvla-checkpoint"  # LeRobot's PEFT fine-tunes a checkpoint
    peft_policy = policy.wrap_with_peft(peft_cli_overrides={"method_type": "LORA", "r": 4})
    optimizer = policy.config.get_optimizer_preset().build(peft_policy.get_optim_params())
    rate_of = {id(p): group["lr"] for group in optimizer.param_groups for p in group["params"]}
    trainable = {name: p for name, p in peft_policy.named_parameters() if p.requires_grad}
    assert {id(p) for p in trainable.values()} == set(rate_of)
    lora = [name for name in trainable if "lora_" in name]
    assert lora and all(rate_of[id(trainable[name])] == 1e-4 for name in lora)
    assert all(".modules_to_save." in name for name in trainable if "lora_" not in name)  # heads, in full
    assert policy.model.backbone.get_input_embeddings().weight.requires_grad is False


def test_attention_implementation_is_a_field_with_the_same_results(make_config, stats):
    ours, pre, _ = build(make_config, stats)
    sdpa, _, _ = build(make_config, stats, attn_implementation="sdpa")
    assert sdpa.model.backbone.config.text_config._attn_implementation == "sdpa"
    assert ours.model.backbone.config.text_config._attn_implementation == "cotinyvla_short_query"
    sdpa.load_state_dict(ours.state_dict())
    observation = pre(env_observation())
    chunk = ours.predict_action_chunk(observation)
    torch.testing.assert_close(sdpa.predict_action_chunk(observation), chunk, rtol=1e-4, atol=1e-4)
    assert [r.think for r in sdpa.chunk_records[0]] == [r.think for r in ours.chunk_records[0]]
    with pytest.raises(ValueError, match="attn_implementation: expected one of"):
        make_config(attn_implementation="flash")


def test_flash_attention_without_its_package_names_the_field(make_config, stats):
    try:
        import flash_attn  # noqa: F401
    except ImportError:
        pass
    else:
        pytest.skip("flash-attn is installed here")
    with pytest.raises(ValueError, match="attn_implementation='flash_attention_2' is not available"):
        build(make_config, stats, attn_implementation="flash_attention_2")


def test_the_fused_optimizer_steps_as_torchs_default_adamw(make_config, stats):
    """The preset is LeRobot's AdamW with `fused=True`, torch's fused kernel with the preset's groups and
    settings: three steps move every weight as LeRobot's default AdamW (torch's foreach kernel) would."""
    settings = dict(optimizer_lr_backbone=0.01, optimizer_lr_heads=0.03, optimizer_betas=(0.8, 0.9))
    policy, _, _ = build(make_config, stats, **settings, optimizer_weight_decay=0.5)
    preset = policy.config.get_optimizer_preset()
    assert preset.type == "adamw"  # LeRobot's own choice: `--optimizer.fused=false` turns it off
    weights = {}
    for build_optimizer in (preset.build, AdamWConfig(**{**asdict(preset), "fused": None}).build):
        parameters = [p for p in policy.parameters() if p.requires_grad]
        start = [p.detach().clone() for p in parameters]
        optimizer = build_optimizer(policy.get_optim_params())
        for step in range(3):
            for index, parameter in enumerate(parameters):
                generator = torch.Generator().manual_seed(step * 1000 + index)
                parameter.grad = torch.randn(parameter.shape, generator=generator)
            optimizer.step()
        weights[optimizer.defaults.get("fused")] = [p.detach().clone() for p in parameters]
        with torch.no_grad():
            for parameter, value in zip(parameters, start, strict=True):
                parameter.copy_(value)
    assert set(weights) == {True, None}
    for fused, default in zip(weights[True], weights[None], strict=True):
        torch.testing.assert_close(fused, default, atol=1e-6, rtol=1e-5)
