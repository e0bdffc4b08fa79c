"""The closed loop computes what training computes: cached prefix, streamed frames and decoding are exact."""

import pytest
import torch
from transformers.integrations.sdpa_attention import sdpa_attention_forward
from transformers.models.qwen3_5.modeling_qwen3_5 import torch_recurrent_gated_delta_rule

from lerobot_cotinyvla.data.paraphrase import is_executable, paraphrases_for
from lerobot_cotinyvla.policy.inference.episode_state import Stream
from lerobot_cotinyvla.policy.kernels import delta_rule
from lerobot_cotinyvla.policy.kernels.short_query_attention import short_query_attention
from lerobot_cotinyvla.policy.modeling_cotinyvla import CoTinyVLAPolicy
from lerobot_cotinyvla.policy.processor_cotinyvla import (
    IMAGE_GRID_THW,
    PIXEL_VALUES,
    make_cotinyvla_pre_post_processors,
)
from lerobot_cotinyvla.policy.vla_model import StreamInputs
from lerobot_cotinyvla.reasoning import GripperState, parse_think
from tests.support.batches import THIRD, WRIST, env_observation, raw_training_batch, training_batch

TASK = "pick up the black bowl next to the ramekin and place it on the plate"
GIVEN_PLAN = "1. reach the bowl\n2. grasp the bowl\n3. place the bowl"


def build(make_config, stats, **overrides):
    torch.manual_seed(0)
    config = make_config(**overrides)
    preprocessor, _ = make_cotinyvla_pre_post_processors(config, stats)
    return CoTinyVLAPolicy(config).eval(), preprocessor


def run_steps(policy, pre, steps: int, **observation):
    """select_action for ``steps`` env steps with a new observation each; the frames and the last chunk."""
    frames, actions = [], []
    for step in range(steps):
        batch = pre(env_observation(seed=step, task=TASK, **observation))
        frames.append((batch[PIXEL_VALUES][0], batch[IMAGE_GRID_THW][0]))
        actions.append(policy.select_action(batch)[0])
        state = batch["observation.state"]
    episode = policy.engine.episodes[0]
    return frames, torch.stack([actions[-1], *episode.actions]), state


def full_recompute(policy, frames, instruction, state, plan_ids=None, think_ids=None):
    """The action chunk from one uncached forward pass over the whole stream (what training computes)."""
    layout = policy.model.layout
    views = policy.config.view_names
    ids = layout.episode_prefix(instruction).ids
    if plan_ids is not None:
        ids += [layout.plan_start_id, *plan_ids, layout.plan_end_id, *layout.newline.ids]
    ids += layout.frame_segment(len(frames), views).ids + layout.chunk_prefix().ids
    if think_ids is not None:
        ids += [layout.think_start_id, *think_ids, layout.think_end_id]
    ids += [layout.query_id]
    inputs = StreamInputs(
        torch.tensor([ids]),
        None,
        torch.cat([patches.flatten(0, 1) for patches, _ in frames]),
        torch.cat([grid for _, grid in frames]),
        state,
    )
    with torch.no_grad():
        hidden, _ = policy.model.hidden_states(inputs)
        return policy.model.action_chunk(hidden[:, -1])[0], hidden[:, -1]


@pytest.mark.parametrize("constrained", [True, False])
def test_streamed_frames_and_cached_prefix_equal_a_full_recompute(make_config, stats, constrained):
    policy, pre = build(make_config, stats, constrained_think=constrained)
    frames, chunk, state = run_steps(policy, pre, 9)  # chunk 2 is due at step 8: frames 1..8 were streamed
    episode = policy.engine.episodes[0]
    record = episode.chunks[-1]
    assert not record.initial and record.streamed_frame_seconds > 0
    expected, _ = full_recompute(policy, frames[1:9], TASK, state, episode.plan_ids, record.think_ids)
    torch.testing.assert_close(chunk, expected, atol=1e-4, rtol=1e-4)


def test_a_multi_token_append_continues_the_gated_deltanet_state(make_config, stats):
    """A multi-token append to a cached stream equals the whole sequence in one pass."""
    policy, pre = build(make_config, stats)
    engine, layout = policy.engine, policy.model.layout
    frames = [(b[PIXEL_VALUES][0], b[IMAGE_GRID_THW][0]) for b in (pre(env_observation(seed=i)) for i in range(8))]
    prefix = layout.episode_prefix(TASK).ids
    rest = layout.frame_segment(8, ["third", "wrist"]).ids + layout.text("Phase: step 1").ids
    with torch.no_grad():
        stream = Stream()
        engine.extend(stream, prefix)
        appended = engine.extend(stream, rest, frames=frames)
        whole = engine.extend(Stream(), prefix + rest, frames=frames)
    torch.testing.assert_close(appended, whole[:, len(prefix) :], atol=1e-4, rtol=1e-4)  # every appended token


@pytest.mark.parametrize("length", [2, 7, 64, 125])
def test_the_single_chunk_delta_rule_equals_the_token_by_token_rule(length):
    generator = torch.Generator().manual_seed(length)
    heads, dim = 4, 16
    query, key, value = (torch.randn(1, length, heads, dim, generator=generator) for _ in range(3))
    g = -3 * torch.rand(1, length, heads, generator=generator)  # strong decay: exp(cumsum) underflows
    beta = torch.rand(1, length, heads, generator=generator)
    state = torch.randn(1, heads, dim, dim, generator=generator)
    expected, expected_state = torch_recurrent_gated_delta_rule(
        query, key, value, g, beta, state, output_final_state=True, use_qk_l2norm_in_kernel=True
    )
    out, final_state = delta_rule.single_chunk_gated_delta_rule(query, key, value, g, beta, state)
    torch.testing.assert_close(out, expected, atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(final_state, expected_state, atol=1e-5, rtol=1e-4)


def test_evaluation_chunk_equals_the_training_forward_on_the_same_stream(make_config, stats):
    # no paraphrase swap: the training stream must hold the very instruction the evaluation saw
    policy, pre = build(make_config, stats, use_plan=False, use_think=False, paraphrase_prob=0.0)
    observation = env_observation()
    evaluated = policy.predict_action_chunk(pre(observation))[0]

    raw = raw_training_batch(batch_size=1)
    raw[THIRD] = observation[THIRD].unsqueeze(1).repeat(1, 8, 1, 1, 1)  # a fresh episode repeats frame 1
    raw[WRIST] = observation[WRIST].unsqueeze(1).repeat(1, 8, 1, 1, 1)
    raw["observation.state"] = observation["observation.state"].unsqueeze(1).repeat(1, 8, 1)
    raw["task"] = observation["task"]
    with torch.no_grad():
        inputs, _ = policy.training_streams.build(training_batch(pre, raw))
        hidden, _ = policy.model.hidden_states(inputs)
        trained = policy.model.action_chunk(hidden[:, -1])[0]
    torch.testing.assert_close(evaluated, trained, atol=1e-4, rtol=1e-4)


def test_a_fresh_window_encodes_its_repeated_first_frame_once(make_config, stats):
    policy, pre = build(make_config, stats, use_plan=False, use_think=False)
    encoded = []
    hook = policy.model.backbone.model.visual.register_forward_hook(
        lambda module, args, kwargs, out: encoded.append(len(kwargs.get("grid_thw", args[-1]))), with_kwargs=True
    )
    policy.select_action(pre(env_observation()))  # the window: frame 1 in all 8 slots of both views
    hook.remove()
    assert encoded == [2]  # one pass over the two views of the one distinct frame, not 16 images


def test_the_frame_window_rolls_one_step_per_call(make_config, stats):
    policy, pre = build(make_config, stats, frames_per_view=4)
    frames = []
    for step in range(6):
        batch = pre(env_observation(seed=step))
        frames.append(batch[PIXEL_VALUES][0])
        policy.engine.observe(batch)
    window = [patches for patches, _ in policy.engine.episodes[0].frames]
    assert len(window) == 4
    for kept, expected in zip(window, frames[-4:], strict=True):
        torch.testing.assert_close(kept, expected)


def test_strided_history_streams_frames_from_before_the_previous_chunk(make_config, stats):
    policy, pre = build(make_config, stats, frames_per_view=4, frame_stride=3, use_think=False)
    frames, chunk, state = run_steps(policy, pre, 9)
    plan_ids = policy.engine.episodes[0].plan_ids
    expected, _ = full_recompute(policy, [frames[i] for i in (0, 2, 5, 8)], TASK, state, plan_ids)
    torch.testing.assert_close(chunk, expected, atol=1e-4, rtol=1e-4)


def test_batched_environments_keep_their_own_episode(make_config, stats):
    policy, pre = build(make_config, stats)
    first, second = env_observation(seed=1), env_observation(seed=2, task="put the bowl on the plate")
    batch = {key: torch.cat([first[key], second[key]]) for key in (THIRD, WRIST, "observation.state")}
    batch["task"] = first["task"] + second["task"]
    together = [policy.select_action(pre(batch)) for _ in range(9)]
    records_together = policy.chunk_records
    policy.reset()
    alone = [policy.select_action(pre(second)) for _ in range(9)]
    torch.testing.assert_close(torch.stack([a[1] for a in together]), torch.cat(alone), atol=1e-5, rtol=1e-5)
    assert [r.think for r in records_together[1]] == [r.think for r in policy.chunk_records[0]]
    assert len(policy.chunk_records) == 1


@pytest.mark.parametrize("seed", range(4))
def test_constrained_think_always_parses_for_an_untrained_model(make_config, stats, seed):
    torch.manual_seed(seed)
    config = make_config(test_time_intervention="given_plan", intervention_text=GIVEN_PLAN)
    policy = CoTinyVLAPolicy(config).eval()
    pre, _ = make_cotinyvla_pre_post_processors(config, stats)
    for step in range(17):
        policy.select_action(pre(env_observation(seed=seed * 100 + step, task=TASK)))
    records = policy.chunk_records[0]
    assert len(records) == 3
    for record in records:
        think = parse_think(record.think, num_plan_steps=3)
        assert think.gripper in GripperState and not record.malformed
        assert record.forward_passes < len(record.think_ids) + 1  # template and forced tokens cost no pass


def test_a_too_small_slot_cap_truncates_cleanly_and_is_counted(make_config, stats):
    policy, pre = build(
        make_config, stats, max_think_slot_tokens=1, test_time_intervention="given_plan", intervention_text=GIVEN_PLAN
    )
    policy.select_action(pre(env_observation(task=TASK)))
    record = policy.chunk_records[0][0]
    think = parse_think(record.think, num_plan_steps=3)
    assert record.truncated and not record.malformed
    assert len(policy.model.layout.text(f" {think.phase}").ids) >= 1


def test_an_unconstrained_think_cut_by_its_cap_is_counted_as_truncated(make_config, stats):
    policy, pre = build(make_config, stats, constrained_think=False, max_think_tokens=3)
    policy.select_action(pre(env_observation(task=TASK)))
    record = policy.chunk_records[0][0]
    assert len(record.think_ids) == 3 and record.truncated and record.malformed


def intervened(make_config, stats, name, text=None, use_think=False):
    policy, pre = build(make_config, stats, use_think=use_think, test_time_intervention=name, intervention_text=text)
    frames, chunk, state = run_steps(policy, pre, 9)
    return policy, frames, chunk, state


@pytest.mark.parametrize(
    ("name", "text", "instruction"),
    [
        ("politeness", None, f"please {TASK}"),
        ("politeness", "kindly", f"kindly {TASK}"),
        ("paraphrase", "grab the black bowl beside the ramekin and put it on the plate", None),
    ],
)
def test_instruction_interventions_change_only_the_instruction(make_config, stats, name, text, instruction):
    policy, frames, chunk, state = intervened(make_config, stats, name, text)
    episode = policy.engine.episodes[0]
    assert episode.instruction == (instruction or text)
    expected, _ = full_recompute(policy, frames[1:9], episode.instruction, state, episode.plan_ids)
    torch.testing.assert_close(chunk, expected, atol=1e-4, rtol=1e-4)


def test_the_default_paraphrase_keeps_the_objects(make_config, stats):
    policy, *_ = intervened(make_config, stats, "paraphrase")
    instruction = policy.engine.episodes[0].instruction
    assert instruction != TASK and is_executable(TASK, instruction)


def test_the_held_out_paraphrase_is_in_no_training_row_and_keeps_the_objects(make_config, stats):
    policy, *_ = intervened(make_config, stats, "held_out_paraphrase")
    instruction = policy.engine.episodes[0].instruction
    training = set(paraphrases_for(TASK, 42))  # what `cotinyvla annotate` writes by default
    assert instruction not in training | {TASK} and is_executable(TASK, instruction)
    assert instruction.endswith(TASK.removeprefix("pick up"))  # only the verb is changed


@pytest.mark.parametrize("name", ["paraphrase", "held_out_paraphrase"])
def test_instruction_interventions_draw_from_their_own_seed_not_the_training_swaps(make_config, stats, name):
    def instruction(**seeds):
        policy, pre = build(make_config, stats, use_think=False, test_time_intervention=name, **seeds)
        run_steps(policy, pre, 1)
        return policy.engine.episodes[0].instruction

    default = instruction()
    assert instruction(paraphrase_seed=7) == default
    assert {instruction(intervention_seed=seed) for seed in range(1, 6)} - {default}


@pytest.mark.parametrize(("name", "plan"), [("empty_plan", ""), ("given_plan", GIVEN_PLAN)])
def test_plan_interventions_replace_the_plan_and_nothing_else(make_config, stats, name, plan):
    policy, frames, chunk, state = intervened(make_config, stats, name, plan or None)
    episode = policy.engine.episodes[0]
    assert episode.plan_text == plan
    plan_ids = policy.model.layout.text(plan).ids
    expected, _ = full_recompute(policy, frames[1:9], TASK, state, plan_ids)
    torch.testing.assert_close(chunk, expected, atol=1e-4, rtol=1e-4)


def test_no_reasoning_removes_both_spans(make_config, stats):
    policy, frames, chunk, state = intervened(make_config, stats, "no_reasoning", use_think=True)
    record = policy.chunk_records[0][-1]
    assert record.plan is None and record.think is None and record.generated_tokens == 0
    expected, _ = full_recompute(policy, frames[1:9], TASK, state)
    torch.testing.assert_close(chunk, expected, atol=1e-4, rtol=1e-4)


@pytest.mark.parametrize(
    ("name", "history"), [("repeat_last_frame", [8] * 8), ("reverse_history", list(range(8, 0, -1)))]
)
def test_history_interventions_reorder_the_frames(make_config, stats, name, history):
    policy, frames, chunk, state = intervened(make_config, stats, name)
    plan_ids = policy.engine.episodes[0].plan_ids
    expected, _ = full_recompute(policy, [frames[i] for i in history], TASK, state, plan_ids)
    torch.testing.assert_close(chunk, expected, atol=1e-4, rtol=1e-4)


@pytest.mark.parametrize(("name", "view"), [("occlude_third", 0), ("occlude_wrist", 1)])
def test_occlusion_blacks_out_one_view_only(make_config, stats, name, view):
    policy, frames, chunk, state = intervened(make_config, stats, name)
    _, pre = build(make_config, stats)
    camera = (THIRD, WRIST)[view]
    black = []
    for step in range(1, 9):
        observation = env_observation(seed=step, task=TASK)
        observation[camera] = torch.zeros_like(observation[camera])
        batch = pre(observation)
        black.append((batch[PIXEL_VALUES][0], batch[IMAGE_GRID_THW][0]))
    kept = [frame for frame, _ in policy.engine.episodes[0].frames]
    for step, (patches, _) in enumerate(black, start=1):
        torch.testing.assert_close(kept[step - 1][view], patches[view])
        torch.testing.assert_close(kept[step - 1][1 - view], frames[step][0][1 - view])
    plan_ids = policy.engine.episodes[0].plan_ids
    expected, _ = full_recompute(policy, black, TASK, state, plan_ids)
    torch.testing.assert_close(chunk, expected, atol=1e-4, rtol=1e-4)


def test_the_summary_counts_every_episode_since_the_policy_was_built(make_config, stats):
    policy, pre = build(make_config, stats, constrained_think=False, max_think_tokens=3)
    for _ in range(2):
        policy.reset()
        for step in range(9):
            policy.select_action(pre(env_observation(seed=step, task=TASK)))
    summary = policy.inference_summary()
    assert (summary["episodes"], summary["chunks"]) == (2, 4)
    assert summary["truncated_spans"] == 4 and summary["malformed_spans"] == 4
    assert summary["steady_chunk_median_s"] > 0 and summary["stage_median_s"]["generation"] > 0


@pytest.mark.parametrize(("queries", "keys", "masked"), [(1, 40, False), (5, 40, True), (6, 6, False), (5, 40, False)])
def test_short_query_attention_equals_sdpa(queries, keys, masked):
    """The eager form taken for short CPU queries computes what SDPA computes, with and without a mask
    (5 queries, 40 keys, no mask: the first pass on an empty static cache)."""
    generator = torch.Generator().manual_seed(queries)
    module = torch.nn.Module().eval()
    module.num_key_value_groups, module.is_causal = 2, True
    query = torch.randn(1, 4, queries, 8, generator=generator)
    key, value = (torch.randn(1, 2, keys, 8, generator=generator) for _ in range(2))
    # SDPA's boolean mask for queries at the end of the cache; None where SDPA runs is_causal itself.
    mask = torch.ones(queries, keys, dtype=torch.bool).tril(keys - queries)[None, None] if masked else None
    expected, _ = sdpa_attention_forward(module, query, key, value, mask, scaling=8**-0.5)
    out, _ = short_query_attention(module, query, key, value, mask, scaling=8**-0.5)
    torch.testing.assert_close(out, expected, atol=1e-5, rtol=1e-5)
