"""The CoTinyVLA policy: training loss, closed-loop action selection, checkpoint wiring."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import torch
import torch.nn.functional as F
from huggingface_hub import snapshot_download
from huggingface_hub.constants import CONFIG_NAME
from lerobot.configs import PreTrainedConfig
from lerobot.distributed import is_main_process
from lerobot.lerobot_types import PolicyOutput, PolicyPrediction
from lerobot.policies import ChunkPolicySpec
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION, OBS_STATE, TRAINING_STATE_DIR, TRAINING_STEP
from lerobot.utils.feature_spec import FeatureSpec
from torch import Tensor, nn
from transformers.trainer_pt_utils import get_parameter_names

from lerobot_cotinyvla.data.cot_columns import CoTLabelIndex
from lerobot_cotinyvla.data.paraphrase import PARAPHRASES_PER_INSTRUCTION
from lerobot_cotinyvla.errors import InputError, InputNotFoundError
from lerobot_cotinyvla.policy.backbone import save_backbone_files
from lerobot_cotinyvla.policy.configuration_cotinyvla import MIXED_PRECISION, CoTinyVLAConfig
from lerobot_cotinyvla.policy.inference.engine import ClosedLoopEngine
from lerobot_cotinyvla.policy.inference.records import summarize_chunks
from lerobot_cotinyvla.policy.processor_cotinyvla import with_state_std_floor
from lerobot_cotinyvla.policy.robot_run import check_robot_names, log_chunks
from lerobot_cotinyvla.policy.training_stream import TrainingStreamBuilder
from lerobot_cotinyvla.policy.vla_model import CoTinyVLAModel

BACKBONE_FOLDER = "backbone"
# transformers' Trainer's no-decay names (biases, norms), plus our reasoning rows and DeltaNet's A_log.
NO_WEIGHT_DECAY_NAMES = [
    r"bias",
    r"layernorm",
    r"rmsnorm",
    r"(?:^|\.)norm(?:$|\.)",
    r"_norm(?:$|\.)",
    r"reasoning_rows",
    r"a_log",  # names are matched lowercased
]
# `--peft.method_type=LORA` defaults: adapters on every projection of the language model (full and
# Gated DeltaNet attention, MLP); the vision encoder stays frozen; the heads and reasoning rows, new to
# CoTinyVLA, train in full and are saved beside the adapter.
LORA_TARGET_MODULES = (
    r"model\.backbone\.model\.language_model\.layers\.\d+\."
    r"(self_attn\.[qkvo]_proj|linear_attn\.(in_proj_qkv|in_proj_z|out_proj)|mlp\.(gate|up|down)_proj)"
)
FULLY_TRAINED_UNDER_PEFT = ["proprio_projector", "action_head", "reasoning_rows"]
logger = logging.getLogger(__name__)


class CoTinyVLAPolicy(PreTrainedPolicy):
    config_class = CoTinyVLAConfig
    name = "cotinyvla"
    # FSDP's wrap units under `--parallelism.dp_shard` (LeRobot hands them to Accelerate): Qwen3.5's own.
    _fsdp_wrap_modules = ["Qwen3_5DecoderLayer", "Qwen3_5VisionBlock"]

    def __init__(
        self,
        config: CoTinyVLAConfig,
        dataset_stats: dict | None = None,
        dataset_meta=None,
        backbone_dir: Path | None = None,
        **kwargs,
    ):
        super().__init__(config)
        config.validate_features()
        if config.flush_cpu_denormals:
            torch.set_flush_denormal(True)
        # LeRobot hands the dataset's metadata exactly when it builds a policy to train (fresh,
        # --policy.path or --resume): then the weights are float32 masters (see CoTinyVLAModel).
        if dataset_meta is not None:
            check_dataset_fits(config, dataset_meta)
            check_paraphrases_exist(config, dataset_meta)
        self.model = CoTinyVLAModel(config, backbone_dir, master_weights=dataset_meta is not None)
        self.training_streams = TrainingStreamBuilder(
            self.model.layout, config, normalised_state_noise(config, dataset_meta)
        )
        self.engine = ClosedLoopEngine(self.model, config)
        if config.predict_reasoning:  # shown in the log as well: LeRobot's policy server does not send it
            log_chunks()

    def get_optim_params(self) -> list[dict]:
        """The paper's two learning rates, each with and without weight decay; LoRA adapters, new
        weights like the heads, get the head rate (1e-4, in the range LoRA is usually trained at).

        As transformers' Trainer does, biases and norms get no weight decay; nor do embeddings (the
        backbone's, tied to its output layer, and the reasoning rows) or Gated DeltaNet's log decay
        rates `A_log`: decaying them pulls toward zero values that are not weights of a product.
        """
        heads = {id(p) for p in self.model.head_parameters()}
        heads |= {id(p) for name, p in self.model.named_parameters() if "lora_" in name}  # new weights too
        decayed = set(get_parameter_names(self.model, [nn.LayerNorm, nn.Embedding], NO_WEIGHT_DECAY_NAMES))
        no_decay = {id(p) for name, p in self.model.named_parameters(remove_duplicate=False) if name not in decayed}
        groups = []
        for lr, in_heads in ((self.config.optimizer_lr_backbone, False), (self.config.optimizer_lr_heads, True)):
            params = [p for p in self.model.parameters() if p.requires_grad and (id(p) in heads) == in_heads]
            groups.append({"params": [p for p in params if id(p) not in no_decay], "lr": lr})
            groups.append({"params": [p for p in params if id(p) in no_decay], "lr": lr, "weight_decay": 0.0})
        return groups

    def _get_default_peft_targets(self) -> dict:
        """LeRobot's `--peft.*` defaults for CoTinyVLA (`LORA_TARGET_MODULES`, `FULLY_TRAINED_UNDER_PEFT`)."""
        return {"target_modules": LORA_TARGET_MODULES, "modules_to_save": list(FULLY_TRAINED_UNDER_PEFT)}

    def update(self) -> None:
        """Called by lerobot-train after every optimizer step: the step the paraphrase draws depend on."""
        self.training_streams.step += 1

    def reset(self) -> None:
        """Forget the episode: frame windows, cached PLANs and queued actions of every environment."""
        self.engine.reset()

    @property
    def chunk_records(self):
        """Per environment, what each chunk of the current episode generated (PLAN, THINK, timing)."""
        return [episode.chunks for episode in self.engine.episodes]

    def inference_summary(self) -> dict:
        """Span counts (truncated, malformed), latencies and stage times over every episode run so far."""
        return summarize_chunks(self.engine.finished + [e.chunks for e in self.engine.episodes if e.chunks])

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        check_compute_dtype(self.config, self.model)
        inputs, targets = self.training_streams.build(batch)
        hidden, _ = self.model.hidden_states(inputs)
        query_positions = inputs.attention_mask.sum(-1) - 1  # the query closes every training stream
        predicted = self.model.action_chunk(hidden[torch.arange(hidden.shape[0]), query_positions])
        action_loss = self.action_l1(predicted, batch[ACTION], batch.get(f"{ACTION}_is_pad"))

        # Position p predicts token p + 1: targets are reasoning tokens (span contents, closing delimiters).
        target_mask = targets[:, 1:]
        if target_mask.any():
            logits = self.model.reasoning_logits(hidden[:, :-1][target_mask])
            reasoning_loss = F.cross_entropy(logits.float(), inputs.input_ids[:, 1:][target_mask])
        else:
            reasoning_loss = hidden.new_zeros(())
        loss = self.config.action_loss_weight * action_loss + self.config.reasoning_loss_weight * reasoning_loss
        return loss, {
            "action_l1": action_loss.item(),
            "reasoning_ce": reasoning_loss.item(),
            "reasoning_tokens": int(target_mask.sum()),
        }

    @staticmethod
    def action_l1(predicted: Tensor, actions: Tensor, is_pad: Tensor | None) -> Tensor:
        error = (predicted - actions.to(predicted.dtype)).abs()
        if is_pad is None:
            return error.mean()
        valid = (~is_pad.bool()).unsqueeze(-1).expand_as(error)
        return error[valid].mean() if valid.any() else error.sum() * 0.0

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor | PolicyOutput:
        """(B, chunk_size, action_dim) normalised chunks for the current observation of every env, with
        their PLAN and THINK when `predict_reasoning` is set.

        The observation joins the frame history once: calling again (here or `select_action`) with the
        same frames, as a caller that asks for several chunks of one observation does, adds nothing.
        """
        self.eval()
        self.engine.observe(batch, chunk_request=True)
        state = batch[OBS_STATE]
        chunks = torch.stack([self.engine.chunk(i, batch, state) for i in range(state.shape[0])])
        return self.with_reasoning(chunks)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor | PolicyOutput:
        """(B, action_dim): the next queued action of every env; a new chunk where its queue is empty. With
        `predict_reasoning`, the step that computes a chunk returns its PLAN and THINK too."""
        self.eval()
        self.engine.observe(batch)
        chunks_before = [len(episode.chunks) for episode in self.engine.episodes]
        actions = self.engine.next_actions(batch, batch[OBS_STATE])
        chunks_after = [len(episode.chunks) for episode in self.engine.episodes]
        return actions if chunks_after == chunks_before else self.with_reasoning(actions)

    def with_reasoning(self, actions: Tensor) -> Tensor | PolicyOutput:
        """``actions`` with each env's PLAN and the THINK of its newest chunk as LeRobot's language
        prediction (styles "plan" and "subtask", as in the CoT columns), when `predict_reasoning` is set."""
        if not self.config.predict_reasoning:
            return actions
        newest = [episode.chunks[-1] for episode in self.engine.episodes]
        language = {
            style: [getattr(chunk, field) or "" for chunk in newest]
            for style, field in (("plan", "plan"), ("subtask", "think"))
            if any(getattr(chunk, field) is not None for chunk in newest)
        }
        return PolicyOutput(action=actions, prediction=PolicyPrediction(language=language)) if language else actions

    def chunk_inference_spec(self) -> ChunkPolicySpec:
        """LeRobot's chunk-serving contract (`lerobot-policy-server`): a call with the current observation
        suffices, as the policy keeps its own frame history, session state that `reset` clears. Served so,
        that history is the observations of the chunk requests, not one per control step as in training
        and in `lerobot-rollout`'s sync inference."""
        if self.config.control_steps_per_row_int != 1:
            raise InputError(
                f"dataset_fps={self.config.dataset_fps}: each chunk row is held for "
                f"{self.config.control_steps_per_row_int} control steps, which only select_action does; chunk "
                "serving executes one row per action: run it with lerobot-rollout's sync inference"
            )
        return ChunkPolicySpec(
            prediction_steps=self.config.chunk_size,
            execution_steps=self.config.n_action_steps,
            current_observation_only=True,
            retains_session_state=True,
        )

    def validate_chunk_input_features(self, features: tuple[FeatureSpec, ...]) -> None:
        """LeRobot's check of a policy server's deployment (the features it admits a robot with), then the
        state's motor names against the checkpoint's; LeRobot checks the action's against `action_feature_names`."""
        super().validate_chunk_input_features(features)
        state = next(feature for feature in features if feature.name == OBS_STATE)
        check_robot_names(self.config, list(state.names) or None, None)

    def _save_pretrained(self, save_directory: Path) -> None:
        """LeRobot's config and weights (gathered from every rank when sharded), then the `backbone/` folder
        `from_pretrained` builds the architecture from; like LeRobot's files, only the main process writes it."""
        super()._save_pretrained(save_directory)
        if is_main_process():
            save_backbone_files(self.model.backbone, self.model.processor, Path(save_directory) / BACKBONE_FOLDER)

    @classmethod
    def from_pretrained(
        cls,
        pretrained_name_or_path: str | Path,
        *,
        config: PreTrainedConfig | None = None,
        strict: bool = True,
        **kwargs,
    ) -> CoTinyVLAPolicy:
        """Load a checkpoint: the architecture and tokenizer come from its `backbone/` folder, so the base
        backbone's weights are never fetched again.

        Strict by default (LeRobot's default is not): a checkpoint that lacks a tensor of the policy, or
        holds one it does not have, raises and names them, instead of leaving random weights behind a
        log line. Tied weights (the backbone's lm_head) are saved once and count as present."""
        path = Path(pretrained_name_or_path)
        if path.is_dir():
            backbone_dir = path / BACKBONE_FOLDER
        else:
            hub_kwargs = {k: kwargs[k] for k in ("revision", "cache_dir", "token", "local_files_only") if k in kwargs}
            backbone_dir = (
                Path(
                    snapshot_download(
                        str(pretrained_name_or_path), allow_patterns=[f"{BACKBONE_FOLDER}/*", CONFIG_NAME], **hub_kwargs
                    )
                )
                / BACKBONE_FOLDER
            )
        if not (backbone_dir / "config.json").is_file():
            if (backbone_dir.parent / "adapter_config.json").is_file():
                raise InputNotFoundError(
                    f"{pretrained_name_or_path} is a PEFT adapter of a CoTinyVLA checkpoint, not the checkpoint: "
                    "load it with lerobot.policies.factory.make_policy (lerobot-eval --policy.path does)"
                )
            raise InputNotFoundError(
                f"{pretrained_name_or_path} has no {BACKBONE_FOLDER}/config.json: not a CoTinyVLA checkpoint"
            )
        if config is None:
            config = PreTrainedConfig.from_pretrained(pretrained_name_or_path, **kwargs)
        saved_fields = json.loads((backbone_dir.parent / CONFIG_NAME).read_text())
        if "prompt_opens_user_turn" not in saved_fields:  # saved by 0.1: trained on its stream
            config.prompt_opens_user_turn = True
        if "action_head_output" not in saved_fields:  # saved before the linear head: trained through tanh
            config.action_head_output = "tanh"
        policy = super().from_pretrained(
            pretrained_name_or_path, config=config, strict=strict, backbone_dir=backbone_dir, **kwargs
        )
        # A lerobot-train checkpoint (checkpoints/NNNNNN/pretrained_model) keeps its step beside it; a
        # resumed run continues the paraphrase draws from there. A PEFT adapter's checkpoint is loaded
        # on its base (this path) with the adapter's config: its step is beside the adapter.
        checkpoint = Path(config.pretrained_path) if config.use_peft and config.pretrained_path else path
        step_file = checkpoint.parent / TRAINING_STATE_DIR / TRAINING_STEP
        if step_file.is_file():
            policy.training_streams.step = int(json.loads(step_file.read_text())["step"])
        return policy


def check_compute_dtype(config: CoTinyVLAConfig, model: CoTinyVLAModel) -> None:
    """A training step must compute in `dtype`, the dtype the checkpoint's inference runs in. Over float32
    master weights that is lerobot-train's autocast, which LeRobot sets from `--accelerator.mixed_precision`
    alone: without this check `--policy.dtype=bfloat16` would train in float32 unnoticed."""
    device_type = model.device.type
    autocast = torch.is_autocast_enabled(device_type)
    compute_dtype = torch.get_autocast_dtype(device_type) if autocast else model.dtype
    if compute_dtype != config.dtype:
        dtype = str(config.dtype).removeprefix("torch.")
        raise InputError(
            f"dtype: the policy computes in {dtype} but this training step runs in "
            f"{str(compute_dtype).removeprefix('torch.')}{' (autocast)' if autocast else ''}; lerobot-train computes "
            f"in --accelerator.mixed_precision's dtype: pass --accelerator.mixed_precision="
            f"{MIXED_PRECISION[config.dtype]} with --policy.dtype={dtype}"
        )


def normalised_state_noise(config: CoTinyVLAConfig, dataset_meta) -> Tensor | None:
    """`state_noise_std` in the normalised units the model sees (the state's std, at least `state_std_floor`)."""
    if config.state_noise_std is None or dataset_meta is None:
        return None
    stats = with_state_std_floor(dataset_meta.stats, config.state_std_floor)[OBS_STATE]
    return torch.tensor(config.state_noise_std, dtype=torch.float32) / torch.as_tensor(stats["std"]).float()


def check_dataset_fits(config: CoTinyVLAConfig, dataset_meta) -> None:
    """Errors a user can act on before the first training step."""
    if config.dataset_fps is None and int(dataset_meta.fps) != config.env_fps:
        logger.info(
            "dataset %s is labelled %s fps; its rows are taken as %s Hz control steps (history frames %s step(s) "
            "apart). Set --policy.dataset_fps only if its rows really are subsampled from the controller.",
            dataset_meta.repo_id,
            dataset_meta.fps,
            config.env_fps,
            config.frame_stride,
        )
    if (config.use_plan or config.use_think) and not dataset_meta.has_language_columns:
        raise InputError(
            f"dataset {dataset_meta.repo_id} has no CoT columns (language_persistent) but use_plan="
            f"{config.use_plan} / use_think={config.use_think}: annotate it with `cotinyvla annotate` or pass "
            "--policy.use_plan=false --policy.use_think=false"
        )


def check_paraphrases_exist(config: CoTinyVLAConfig, dataset_meta) -> None:
    """A swap probability with nothing to swap in would silently train those episodes without augmentation."""
    if config.paraphrase_prob == 0:
        return
    episodes = dataset_meta.episodes
    if dataset_meta.has_language_columns:
        missing = set(CoTLabelIndex.from_dataset(dataset_meta.root).episodes_without_paraphrases())
    else:
        missing = set(episodes["episode_index"])
    if missing:
        instructions = sorted(
            {
                task
                for episode, tasks in zip(episodes["episode_index"], episodes["tasks"], strict=True)
                if episode in missing
                for task in tasks
            }
        )
        raise InputError(
            f"paraphrase_prob={config.paraphrase_prob} but dataset {dataset_meta.repo_id} has no paraphrase "
            f"('task_aug') rows to swap in for {len(missing)} episode(s), instruction(s) {instructions}: write them "
            f"with `cotinyvla annotate` ({PARAPHRASES_PER_INSTRUCTION} per instruction; it lists those its lexicon "
            "cannot paraphrase, give those with --paraphrases JSON) or pass --policy.paraphrase_prob=0"
        )
