"""Configuration of the CoTinyVLA policy (`--policy.type=cotinyvla`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from fractions import Fraction

import torch
from lerobot.configs import FeatureType, NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamWConfig
from lerobot.utils.constants import ACTION, OBS_STATE

from lerobot_cotinyvla.envs.libero import LIBERO_FPS, THIRD_PERSON_KEY, WRIST_KEY
from lerobot_cotinyvla.errors import InputError
from lerobot_cotinyvla.policy.inference.interventions import Intervention
from lerobot_cotinyvla.policy.optimizer import FusedAdamWConfig  # noqa: F401  (registers 0.6 configs' adamw_fused)
from lerobot_cotinyvla.policy.scheduler import DECAYS, WarmupRatioSchedulerConfig

VIEW_CHOICES = ("both", "third", "wrist")
DTYPE_CHOICES = (torch.float32, torch.bfloat16)
# lerobot-train's `--accelerator.mixed_precision` that computes in each dtype over float32 master weights.
MIXED_PRECISION = {torch.float32: "no", torch.bfloat16: "bf16"}
ACTION_HEAD_OUTPUTS = ("linear", "tanh")
ATTENTION_IMPLEMENTATIONS = ("short_query", "sdpa", "flash_attention_2")


# The feature types whose normalisation the model relies on (STATE feeds an MLP: any mode will do).
SUPPORTED_NORMALIZATION = {
    "VISUAL": (NormalizationMode.IDENTITY, "the backbone's image processor normalises frames in [0, 1] itself"),
    "ACTION": (
        NormalizationMode.MIN_MAX,
        "the executed chunk is clamped to [-1, 1], the dataset's action range only in min/max units",
    ),
}


@PreTrainedConfig.register_subclass("cotinyvla")
@dataclass
class CoTinyVLAConfig(PreTrainedConfig):
    """CoTinyVLA: a Qwen3.5 vision-language backbone that writes a PLAN and a THINK before an action chunk.

    Defaults reproduce the paper's main model on LIBERO (Qwen3.5-0.8B, 8 third-person + 8 wrist frames at
    224x224, PLAN + THINK, paraphrase swap p=0.8, loss 1.0 * L1 + 0.1 * CE, AdamW 2e-5 / 1e-4, 3% warmup).

    Fields a user most likely changes:
        backbone: Hub id or local folder of a Qwen3.5 checkpoint (`cotinyvla tiny-backbone DIR` writes a
            tiny one for CPU runs and tests).
        third_person_camera / wrist_camera: dataset or env keys of the two views (LeRobot takes
            `--rename_map` only with a pretrained checkpoint).
        frame_stride: history frames are `frame_stride` control steps apart (env steps at env_fps
            Hz), in training and in evaluation alike; 1 (default) is the paper's eight consecutive
            control steps. A dataset row is taken to be one control step, whatever fps its
            `meta/info.json` states: the public LIBERO LeRobot datasets are labelled 10 fps but hold one
            row per control step of LIBERO's env, and policies execute their chunks one row per step.
        state_dim / action_dim: sizes of `observation.state` and `action`; unset, they are the dataset's
            (LIBERO: 8 and 7, Franka Kitchen: 9 and 9) and are saved with the checkpoint. A size given
            here must match the dataset's.
        dataset_fps: only for a dataset whose rows really are subsampled from the controller: the rate
            its rows were recorded at (e.g. half env_fps for every other control step). A row is
            then env_fps / dataset_fps control steps (a whole number): frame_stride must span whole
            rows, and each executed row's action is held for that many steps, so a chunk of
            chunk_size rows lasts as long in execution as in the recording.
        state_std_floor: training and inference: the least standard deviation each `observation.state`
            entry is normalised by, one per entry in the entry's own units (None, default: the dataset's
            own). A state entry the demonstrations barely move (a scripted expert's end-effector
            orientation: 0.003-0.03 rad) is controller jitter; divided by its own spread it becomes the
            policy's largest input, and a few hundredths of a radian more drift in closed loop than in the
            recording read as another phase (docs/training.md). One floor per entry because the entries'
            units differ: a floor of 0.05 rad on the orientation, applied to the fingers too (whose
            0.04 m of travel spread 0.018), divided the open-closed difference by 2.8 and the THINK named
            the lift with the fingers still open. The floored std is saved with the checkpoint's
            normaliser; fine-tuning with `lerobot-train --policy.path=...` replaces it with the new
            dataset's plain statistics (LeRobot's normaliser override), `--resume` keeps it.
        state_noise_std: training only: Gaussian noise added to `observation.state`, one standard
            deviation per state entry in the state's own units (None, default: none). What the
            demonstrations hold still but closed loop does not (a scripted expert's orientation) is
            then no cue a policy can memorise its phases by.
        dtype: the compute dtype. Training keeps float32 master weights and computes in dtype under
            lerobot-train's autocast, which LeRobot sets from `--accelerator.mixed_precision`, not from
            the policy: bfloat16 goes with `--accelerator.mixed_precision=bf16` (MIXED_PRECISION), and
            a training step computing in another dtype is refused. Inference (lerobot-eval) stores the
            weights in dtype.
        gradient_checkpointing, freeze_vision_encoder: memory and speed knobs for real training.
        attn_implementation: "short_query" (default) gives the language model our CPU kernel for
            inference calls with few queries (`kernels/short_query_attention.py`) and SDPA for every
            other call (training, long prefills, GPUs), the vision encoder SDPA; "sdpa" is SDPA
            everywhere; "flash_attention_2", what the paper trains with, needs a CUDA GPU and the
            flash-attn package.

    Ablation switches (one config file per row of the paper's ablation table in `configs/policy/`):
        views: "both", "third" (third-person only) or "wrist" (wrist only).
        frames_per_view: history length per view (paper: 8, 4 or 1).
        use_plan / use_think: train and run with the episode PLAN and/or the chunk THINK span.
        paraphrase_prob: probability that a training sample's instruction is swapped for a paraphrase.

    Other fields:
        backbone_architecture: "qwen3.5-0.8b" builds the full-size architecture with random weights
            around `backbone`'s processor (parameter-count and memory checks without the weights).
        load_backbone_weights: load `backbone`'s pretrained weights for a fresh policy.
        proprio_hidden_dim: hidden width of the 2-layer proprio MLP (8 -> 1024 -> hidden: ~1M params).
        action_head_hidden_dim: hidden width of the 2-layer action head on the query token.
        action_head_output: "linear" trains the head's raw output against the min/max-normalised
            actions and clamps it to [-1, 1] at inference; "tanh" squashes it in training too, as
            version 0.1 did (its checkpoints, whose config.json lacks this field, load with it). A
            scripted or teleoperated expert's actions sit at the range's ends (the gripper always, a
            saturated position command often), where tanh's gradient vanishes and L1 under-shoots.
        max_plan_tokens / max_think_tokens: greedy-decoding caps at inference; with constrained_think
            the THINK is decoded under its schema instead (template inserted, Gripper one of three
            values, Phase step one of the PLAN's) and each free slot is capped at
            max_think_slot_tokens. The paper's 120 cannot hold the rule teacher's 12-step PLANs of
            libero_10's two-object tasks (106 pre-tokenizer pieces, each at least one token), so the
            PLAN cap is 192; the longest THINK is 47 tokens and the longest subgoal 16, with the tiny
            tokenizer, which splits words more finely than Qwen3.5's (tests/test_reasoning_caps.py).
        prepack_cpu_linears: bfloat16 inference on the CPU keeps oneDNN-prepacked weights (a decode
            step's weight products about 1.5x faster, one more copy of the weights in host memory).
        flush_cpu_denormals: the policy sets the CPU's flush-to-zero mode (`torch.set_flush_denormal`, for
            the process's compute thread) when it is built. The triangular solves of the Gated DeltaNet
            layers' delta rule make float32 values below 1.2e-38 that the CPU computes with slow
            microcode: flushed, a training step of the quickstart's model is 1.4-1.9x faster at
            batch 8 on one core (`benchmarks/denormals_cpu.py`). Such values change no result at float32's
            resolution. No effect on CUDA.
        compile_generation / compile_backend / static_cache_tokens: run every generation pass (each
            pass of a chunk or a PLAN after its first) through `torch.compile` on one static cache of
            static_cache_tokens tokens (`generation_graphs.py`). On CUDA the "inductor" backend replays
            CUDA graphs ("reduce-overhead"), which removes the kernel-launch overhead that dominates a
            one-token pass; the first chunk pays the compilation. Off by default.
        test_time_intervention / intervention_text: the paper's test-time interventions
            (`interventions.INTERVENTIONS`: empty_plan, given_plan, no_reasoning, repeat_last_frame,
            reverse_history, occlude_third, occlude_wrist, paraphrase, held_out_paraphrase, politeness).
        intervention_seed: seeds the instruction interventions, apart from the training swap's
            paraphrase_seed: `paraphrase` takes paraphrase #0 of the set `cotinyvla annotate --seed`
            generates (42, its default, is the training set), `held_out_paraphrase` draws its rewrite.
        action_loss_weight / reasoning_loss_weight: alpha and beta of the paper's loss.
        prompt_opens_user_turn: open the stream with Qwen's `<|im_start|>user` turn marker and never
            close it, as version 0.1 did. The stream is not a chat, so it now has no marker; a
            checkpoint saved by 0.1 (its config.json lacks this field) loads with it set to true.
        state_feature_names / action_feature_names: the names of `observation.state` and `action` in
            the training dataset, in its order, saved with the checkpoint. LeRobot maps the tensors to a
            robot's motors by position: lerobot-rollout orders a robot's motors by these names, and a
            policy server's deployment must declare them, in this order (`policy/robot_run.py`). None
            (checkpoints saved before 0.2.1): not checked.
        predict_reasoning: `select_action` and `predict_action_chunk` return each new chunk's PLAN and
            THINK with its actions, as LeRobot's language prediction ("plan", "subtask"), which
            `lerobot-rollout --display_data=true` shows; every chunk is logged too (off: bare actions).
    """

    # Action chunking: 8 actions per forward pass, executed open loop.
    n_obs_steps: int = 1
    chunk_size: int = 8
    n_action_steps: int = 8

    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.MEAN_STD,
            "ACTION": NormalizationMode.MIN_MAX,
        }
    )

    # Backbone.
    backbone: str = "Qwen/Qwen3.5-0.8B"
    backbone_architecture: str | None = None
    load_backbone_weights: bool = True
    dtype: torch.dtype = torch.float32
    gradient_checkpointing: bool = False
    freeze_vision_encoder: bool = False
    attn_implementation: str = "short_query"

    # Observation stream.
    third_person_camera: str = THIRD_PERSON_KEY
    wrist_camera: str = WRIST_KEY
    views: str = "both"
    frames_per_view: int = 8
    frame_stride: int = 1
    env_fps: int = LIBERO_FPS
    dataset_fps: int | None = None
    image_size: int = 224
    state_dim: int | None = None
    action_dim: int | None = None
    state_std_floor: list[float] | None = None
    state_noise_std: list[float] | None = None
    # The dataset's motor names, in its order (LeRobot's `make_policy` fills them; see Other fields).
    state_feature_names: list[str] | None = None
    action_feature_names: list[str] | None = None

    # Heads.
    proprio_hidden_dim: int = 1024
    action_head_hidden_dim: int = 1024
    action_head_output: str = "linear"

    # Reasoning.
    prompt_opens_user_turn: bool = False  # the 0.1 stream (see Other fields); set for 0.1 checkpoints on load
    use_plan: bool = True
    use_think: bool = True
    max_plan_tokens: int = 192
    max_think_tokens: int = 120

    # Inference.
    constrained_think: bool = True
    max_think_slot_tokens: int = 24
    prepack_cpu_linears: bool = True
    flush_cpu_denormals: bool = True
    compile_generation: bool = False
    compile_backend: str = "inductor"
    static_cache_tokens: int = 2048
    test_time_intervention: str = "none"
    intervention_text: str | None = None
    intervention_seed: int = 42
    predict_reasoning: bool = False

    # Instruction augmentation (training only).
    paraphrase_prob: float = 0.8
    paraphrase_seed: int = 42

    # Loss.
    action_loss_weight: float = 1.0
    reasoning_loss_weight: float = 0.1

    # Training preset.
    optimizer_lr_backbone: float = 2e-5
    optimizer_lr_heads: float = 1e-4
    optimizer_betas: tuple[float, float] = (0.9, 0.999)
    optimizer_weight_decay: float = 0.01
    optimizer_grad_clip_norm: float = 1.0
    scheduler_warmup_ratio: float = 0.03
    scheduler_decay: str = "constant"  # after the warmup: constant (the paper says nothing else) or cosine to zero

    def __post_init__(self) -> None:
        if isinstance(self.dtype, str):  # a name, as Python callers and configs before LeRobot 0.7 give it
            self.dtype = getattr(torch, self.dtype.removeprefix("torch."), self.dtype)
        if self.dtype not in DTYPE_CHOICES:
            names = [str(d).removeprefix("torch.") for d in DTYPE_CHOICES]
            raise InputError(f"dtype: expected one of {names}, got {self.dtype!r}")
        super().__post_init__()
        if self.views not in VIEW_CHOICES:
            raise InputError(f"views: expected one of {VIEW_CHOICES}, got {self.views!r}")
        if self.scheduler_decay not in DECAYS:
            raise InputError(f"scheduler_decay: expected one of {DECAYS}, got {self.scheduler_decay!r}")
        if self.attn_implementation not in ATTENTION_IMPLEMENTATIONS:
            raise InputError(
                f"attn_implementation: expected one of {ATTENTION_IMPLEMENTATIONS}, got {self.attn_implementation!r}"
            )
        if self.action_head_output not in ACTION_HEAD_OUTPUTS:
            raise InputError(
                f"action_head_output: expected one of {ACTION_HEAD_OUTPUTS}, got {self.action_head_output!r}"
            )
        for feature_type, (supported, why) in SUPPORTED_NORMALIZATION.items():
            mode = self.normalization_mapping.get(feature_type)
            if mode != supported:
                raise InputError(
                    f"normalization_mapping['{feature_type}']: CoTinyVLA supports only {supported.value} ({why}), "
                    f"got {mode.value if isinstance(mode, NormalizationMode) else mode!r}"
                )
        for field_name in ("state_std_floor", "state_noise_std"):
            stds = getattr(self, field_name)
            if stds is not None and any(std < 0 for std in stds):
                raise InputError(f"{field_name}: expected standard deviations of at least 0, got {stds}")
        if self.frames_per_view < 1:
            raise InputError(f"frames_per_view: expected at least 1, got {self.frames_per_view}")
        if self.n_action_steps > self.chunk_size:
            raise InputError(f"n_action_steps ({self.n_action_steps}) cannot exceed chunk_size ({self.chunk_size})")
        if self.n_obs_steps != 1:
            raise InputError(
                "n_obs_steps: CoTinyVLA keeps its own frame history (frames_per_view); leave n_obs_steps=1"
            )
        if not 0.0 <= self.paraphrase_prob <= 1.0:
            raise InputError(f"paraphrase_prob: expected a probability in [0, 1], got {self.paraphrase_prob}")
        if self.image_size % 32:
            raise InputError(
                f"image_size: Qwen3.5 encodes 32x32-pixel blocks (16-px patches merged 2x2); got {self.image_size}"
            )
        if self.max_think_slot_tokens < 1:
            raise InputError(f"max_think_slot_tokens: expected at least 1, got {self.max_think_slot_tokens}")
        if self.compile_generation:
            from torch import _dynamo

            backends = _dynamo.list_backends(exclude_tags=())
            if self.compile_backend not in backends:
                raise InputError(
                    f"compile_backend: expected one of torch.compile's backends {backends}, got "
                    f"{self.compile_backend!r}"
                )
            if self.static_cache_tokens < 1:
                raise InputError(f"static_cache_tokens: expected at least 1, got {self.static_cache_tokens}")
        Intervention(self.test_time_intervention, self.intervention_text)  # validates the names
        self.control_steps_per_row_int  # noqa: B018  (validates dataset_fps against env_fps)
        self.frame_stride_in_dataset_rows  # noqa: B018  (validates frame_stride against dataset_fps)

    @property
    def control_steps_per_row(self) -> Fraction:
        """Control steps a dataset row spans: 1 unless `dataset_fps` says the rows are subsampled."""
        return Fraction(self.env_fps, self.dataset_fps or self.env_fps)

    @property
    def control_steps_per_row_int(self) -> int:
        """`control_steps_per_row` as the whole number of control steps each executed row is held for."""
        steps = self.control_steps_per_row
        if steps.denominator != 1:
            raise InputError(
                f"dataset_fps: {self.dataset_fps} rows per second is not a whole fraction of the {self.env_fps} Hz "
                f"controller; expected a dataset_fps that divides env_fps (e.g. {self.env_fps // 2})"
            )
        return int(steps)

    @property
    def frame_stride_in_dataset_rows(self) -> int:
        """Dataset rows between two history frames (frame_stride is in control steps)."""
        stride = self.frame_stride / self.control_steps_per_row
        if stride.denominator != 1 or stride < 1:
            raise InputError(
                f"frame_stride: {self.frame_stride} control step(s) is {float(stride)} rows of a dataset recorded at "
                f"dataset_fps={self.dataset_fps} from a {self.env_fps} Hz controller; choose a frame_stride that "
                f"spans whole rows (e.g. --policy.frame_stride={int(self.control_steps_per_row)})"
            )
        return int(stride)

    @property
    def camera_keys(self) -> list[str]:
        """The cameras in the stream, third-person first (the order of the frame markers)."""
        return {
            "both": [self.third_person_camera, self.wrist_camera],
            "third": [self.third_person_camera],
            "wrist": [self.wrist_camera],
        }[self.views]

    @property
    def view_names(self) -> list[str]:
        """Marker names of the views in the stream ("third" -> "[Third frame i]")."""
        return {"both": ["third", "wrist"], "third": ["third"], "wrist": ["wrist"]}[self.views]

    @property
    def observation_delta_indices(self) -> list[int]:
        stride = self.frame_stride_in_dataset_rows
        return [-(self.frames_per_view - 1 - i) * stride for i in range(self.frames_per_view)]

    @property
    def action_delta_indices(self) -> list[int]:
        return list(range(self.chunk_size))

    @property
    def reward_delta_indices(self) -> None:
        return None

    def get_optimizer_preset(self) -> AdamWConfig:
        """LeRobot's AdamW in torch's fused kernel: one pass over every parameter per step instead of the
        dozen `foreach` passes of the default, the same update (`benchmarks/training_step_cpu.py`).

        `lr` is the head rate; the policy's parameter groups carry the backbone rate themselves."""
        return AdamWConfig(
            lr=self.optimizer_lr_heads,
            betas=self.optimizer_betas,
            weight_decay=self.optimizer_weight_decay,
            grad_clip_norm=self.optimizer_grad_clip_norm,
            fused=True,
        )

    def get_scheduler_preset(self) -> WarmupRatioSchedulerConfig:
        return WarmupRatioSchedulerConfig(warmup_ratio=self.scheduler_warmup_ratio, decay=self.scheduler_decay)

    def set_dataset_feature_metadata(self, features: dict) -> None:
        """Keep the dataset's state and action names: LeRobot's `make_policy` calls this with the dataset's
        features when it builds a policy to train."""
        self.state_feature_names = list(features.get(OBS_STATE, {}).get("names") or []) or None
        self.action_feature_names = list(features.get(ACTION, {}).get("names") or []) or None

    def validate_features(self) -> None:
        image_keys = set(self.image_features)
        missing = [key for key in self.camera_keys if key not in image_keys]
        if missing:
            raise InputError(
                f"CoTinyVLA expects camera(s) {missing} (views={self.views!r}) but the input features have "
                f"{sorted(image_keys) or 'no cameras'}. Name yours with --policy.third_person_camera / "
                "--policy.wrist_camera or, fine-tuning a checkpoint, map them onto its own with --rename_map, e.g. "
                f'--rename_map=\'{{"observation.images.agentview": "{self.third_person_camera}"}}\'.'
            )
        self.resolve_feature_sizes()

    def resolve_feature_sizes(self) -> None:
        """Take state_dim and action_dim from the features where unset; a size that is set must match."""
        state, action = self.robot_state_feature, self.action_feature
        if state is None or state.type is not FeatureType.STATE or len(state.shape) != 1:
            raise InputError(
                f"CoTinyVLA needs a 1-d 'observation.state' (LIBERO: eef position 3, axis-angle 3, fingers 2), "
                f"got {state}"
            )
        if action is None or len(action.shape) != 1:
            raise InputError(
                f"action: expected a 1-d action feature (LIBERO: 6 end-effector deltas + gripper), got {action}"
            )
        for field_name, feature, name in (("state_dim", state, "observation.state"), ("action_dim", action, "action")):
            size = getattr(self, field_name)
            if size is None:
                setattr(self, field_name, feature.shape[0])
            elif tuple(feature.shape) != (size,):
                raise InputError(
                    f"{name}: expected shape ({size},) (--policy.{field_name}={size}), got {tuple(feature.shape)}; "
                    f"leave {field_name} unset to take the dataset's"
                )
        for field_name in ("state_std_floor", "state_noise_std"):
            stds = getattr(self, field_name)
            if stds is not None and len(stds) != self.state_dim:
                raise InputError(
                    f"{field_name}: expected one standard deviation per state entry ({self.state_dim}), got {len(stds)}"
                )
