"""Pre- and post-processing pipelines of the CoTinyVLA policy.

Each step is a registered LeRobot processor step, so a saved pipeline reloads by name. LeRobot's own
steps keep their standard names (`rename_observations_processor`, `device_processor`,
`normalizer_processor`, `unnormalizer_processor`), which lerobot-train and lerobot-eval override on reload.
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from lerobot.configs import PipelineFeatureType, PolicyFeature
from lerobot.processor import (
    PolicyAction,
    PolicyProcessorPipeline,
    ProcessorStep,
    ProcessorStepRegistry,
    TransitionKey,
    make_default_policy_processor_steps,
    make_policy_processor_pipelines,
)
from lerobot.utils.constants import OBS_STATE
from transformers.models.qwen2_vl import Qwen2VLImageProcessor

from lerobot_cotinyvla.errors import InputError
from lerobot_cotinyvla.policy.backbone import load_processor
from lerobot_cotinyvla.policy.configuration_cotinyvla import CoTinyVLAConfig

# Keys the vision step adds to the observation (batch-first tensors).
PIXEL_VALUES = "observation.cotinyvla.pixel_values"  # (B, frames * views, patches, patch_dim)
IMAGE_GRID_THW = "observation.cotinyvla.image_grid_thw"  # (B, frames * views, 3)


def is_training_transition(transition: dict) -> bool:
    """Training batches carry the demonstrated actions; observations from an env do not."""
    return transition.get(TransitionKey.ACTION) is not None


UNIT_RANGE_SLACK = 1e-3  # resampling and video decoding may overshoot [0, 1] by rounding


@ProcessorStepRegistry.register(name="cotinyvla_frame_history")
class FrameHistoryStep(ProcessorStep):
    """Check the cameras and the state and give every view a (B, frames, C, H, W) history.

    In training the history comes from the dataset through the config's delta indices (LeRobot repeats
    the first frame of an episode where the window reaches before it). From an env each call carries
    one frame per view, (B, C, H, W): it becomes a history of one, and the policy's rolling frame buffer
    (reset by `policy.reset()`, the only hook LeRobot's eval loop calls between episodes) builds the window.
    """

    def __init__(self, camera_keys: list[str], frames_per_view: int, state_dim: int):
        self.camera_keys = list(camera_keys)
        self.frames_per_view = frames_per_view
        self.state_dim = state_dim

    def __call__(self, transition: dict) -> dict:
        transition = transition.copy()
        observation = dict(transition[TransitionKey.OBSERVATION])
        missing = [key for key in self.camera_keys if key not in observation]
        if missing:
            present = sorted(k for k in observation if k.startswith("observation.images"))
            raise InputError(
                f"missing camera(s) {missing}; the batch has {present or 'no cameras'}. Map your keys with "
                f'--rename_map, e.g. --rename_map=\'{{"{present[0] if present else "observation.images.cam"}": '
                f'"{missing[0]}"}}\''
            )
        for key in self.camera_keys:
            frames = observation[key]
            if frames.dim() == 4:
                frames = frames.unsqueeze(1)
            if frames.dim() != 5 or frames.shape[2] != 3:
                raise InputError(f"{key}: expected (B, C=3, H, W) or (B, T, 3, H, W) images, got {tuple(frames.shape)}")
            if is_training_transition(transition) and frames.shape[1] != self.frames_per_view:
                raise InputError(
                    f"{key}: expected a history of {self.frames_per_view} frames from the dataset's delta "
                    f"indices, got {frames.shape[1]}"
                )
            observation[key] = frames
        state = observation.get(OBS_STATE)
        if state is None:
            raise InputError(f"missing {OBS_STATE} ({self.state_dim} values: eef position, axis-angle, fingers)")
        if state.shape[-1] != self.state_dim:
            raise InputError(f"{OBS_STATE}: expected {self.state_dim} values per step, got {state.shape[-1]}")
        if not torch.isfinite(state).all():
            raise InputError(f"{OBS_STATE}: contains NaN or infinite values; check the robot state source")
        transition[TransitionKey.OBSERVATION] = observation
        return transition

    def get_config(self) -> dict[str, Any]:
        return {"camera_keys": self.camera_keys, "frames_per_view": self.frames_per_view, "state_dim": self.state_dim}

    def transform_features(self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]):
        return features


def checked_unit_range(key: str, frames: torch.Tensor) -> torch.Tensor:
    """Frames as LeRobot's processors hand them over: floating point in [0, 1]. A uint8 frame or a
    0-255 float (a Python caller's, a robot client's) would otherwise be clamped to an all-white image."""
    low, high = frames.min().item(), frames.max().item()
    if not frames.is_floating_point() or low < -UNIT_RANGE_SLACK or high > 1 + UNIT_RANGE_SLACK:
        raise InputError(
            f"{key}: expected float frames in [0, 1] (LeRobot's image convention), got dtype {frames.dtype} with"
            f" values in [{low:.3g}, {high:.3g}] (convert 0-255 frames to float and divide by 255)"
        )
    return frames


@ProcessorStepRegistry.register(name="cotinyvla_resize_frames")
class ResizeFramesStep(ProcessorStep):
    """Resize every frame to image_size x image_size (the paper's 224), keeping values in [0, 1]."""

    def __init__(self, camera_keys: list[str], image_size: int):
        self.camera_keys = list(camera_keys)
        self.image_size = image_size

    def __call__(self, transition: dict) -> dict:
        transition = transition.copy()
        observation = dict(transition[TransitionKey.OBSERVATION])
        for key in self.camera_keys:
            frames = checked_unit_range(key, observation[key]).float()
            if frames.shape[-2:] != (self.image_size, self.image_size):
                batch, steps = frames.shape[:2]
                frames = F.interpolate(
                    frames.flatten(0, 1),
                    size=(self.image_size, self.image_size),
                    mode="bilinear",
                    antialias=True,
                    align_corners=False,
                ).unflatten(0, (batch, steps))
            observation[key] = frames.clamp(0.0, 1.0)
        transition[TransitionKey.OBSERVATION] = observation
        return transition

    def get_config(self) -> dict[str, Any]:
        return {"camera_keys": self.camera_keys, "image_size": self.image_size}

    def transform_features(self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]):
        for key in self.camera_keys:
            if key in features.get(PipelineFeatureType.OBSERVATION, {}):
                feature = features[PipelineFeatureType.OBSERVATION][key]
                features[PipelineFeatureType.OBSERVATION][key] = PolicyFeature(
                    type=feature.type, shape=(3, self.image_size, self.image_size)
                )
        return features


@ProcessorStepRegistry.register(name="cotinyvla_instruction")
class InstructionStep(ProcessorStep):
    """Check that every sample carries a non-empty instruction (`task`) and strip it."""

    def __call__(self, transition: dict) -> dict:
        transition = transition.copy()
        data = dict(transition.get(TransitionKey.COMPLEMENTARY_DATA) or {})
        tasks = data.get("task")
        if tasks is None:
            raise InputError("task: the batch has no instruction ('task'); CoTinyVLA is language-conditioned")
        tasks = [tasks] if isinstance(tasks, str) else list(tasks)
        for i, task in enumerate(tasks):
            if not isinstance(task, str) or not task.strip():
                raise InputError(f"task: sample {i} has an empty instruction ({task!r}); expected a sentence")
        data["task"] = [task.strip() for task in tasks]
        transition[TransitionKey.COMPLEMENTARY_DATA] = data
        return transition

    def transform_features(self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]):
        return features


def qwen_vision_patches(images: torch.Tensor, processor: Qwen2VLImageProcessor) -> tuple[torch.Tensor, torch.Tensor]:
    """What ``processor`` returns for (N, 3, H, W) still images in [0, 1] with ``do_resize=False,
    do_rescale=False`` (`pixel_values`, `image_grid_thw`), as four tensor operations on the images'
    device: normalise, repeat each image over the temporal patch, cut 16x16 patches, order them so that
    each 2x2 merge group is contiguous. transformers' processor loops over image groups on the host;
    this is 2.5x faster on the CPU (`cotinyvla bench --what input`) and runs on the GPU after the
    device step (tested equal to it).
    """
    n, channels, height, width = images.shape
    patch, merge, temporal = processor.patch_size, processor.merge_size, processor.temporal_patch_size
    if height % (patch * merge) or width % (patch * merge):
        raise InputError(f"frames of {height}x{width} pixels: expected multiples of {patch * merge}")
    if processor.do_normalize:
        mean = torch.tensor(processor.image_mean, dtype=images.dtype, device=images.device).view(1, -1, 1, 1)
        std = torch.tensor(processor.image_std, dtype=images.dtype, device=images.device).view(1, -1, 1, 1)
        images = (images - mean) / std
    grid_h, grid_w = height // patch, width // patch
    patches = images.unsqueeze(1).expand(n, temporal, channels, height, width)
    patches = patches.reshape(n, temporal, channels, grid_h // merge, merge, patch, grid_w // merge, merge, patch)
    patches = patches.permute(0, 3, 6, 4, 7, 2, 1, 5, 8)  # (n, h/m, w/m, m, m, C, T, p, p)
    patches = patches.reshape(n * grid_h * grid_w, channels * temporal * patch * patch)
    grid = torch.tensor([1, grid_h, grid_w], device=images.device).expand(n, 3)
    return patches, grid


@ProcessorStepRegistry.register(name="cotinyvla_vision_patches")
class VisionPatchesStep(ProcessorStep):
    """Turn the frames into Qwen3.5 vision patches, as the backbone's own image processor would.

    The image processor's settings are part of the step's config, so a saved pipeline reloads without
    the backbone. Frames are already `image_size` square (a multiple of 32), so the processor does not
    resize them again: Qwen3.5's default minimum of 256x256 pixels would otherwise upscale 224x224.
    Output order is the stream's: time-major, then view (third-person before wrist).
    """

    def __init__(self, camera_keys: list[str], image_processor: dict | str):
        self.camera_keys = list(camera_keys)
        if isinstance(image_processor, str):
            image_processor = load_processor(image_processor).image_processor.to_dict()
        self.image_processor_config = image_processor
        self.image_processor = Qwen2VLImageProcessor.from_dict(image_processor)

    def __call__(self, transition: dict) -> dict:
        transition = transition.copy()
        observation = dict(transition[TransitionKey.OBSERVATION])
        frames = torch.stack([observation[key] for key in self.camera_keys], dim=2)  # (B, T, V, C, H, W)
        batch, steps, views = frames.shape[:3]
        patches, grid = qwen_vision_patches(frames.flatten(0, 2), self.image_processor)
        observation[PIXEL_VALUES] = patches.reshape(batch, steps * views, -1, patches.shape[-1])
        observation[IMAGE_GRID_THW] = grid.reshape(batch, steps * views, 3)
        transition[TransitionKey.OBSERVATION] = observation
        return transition

    def get_config(self) -> dict[str, Any]:
        return {"camera_keys": self.camera_keys, "image_processor": self.image_processor_config}

    def transform_features(self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]):
        return features


def with_state_std_floor(
    dataset_stats: dict[str, dict[str, Any]] | None, floor: list[float] | None
) -> dict[str, dict[str, Any]] | None:
    """The statistics with each `observation.state` entry's std raised to at least its ``floor`` (saved
    with the normaliser, so a checkpoint's evaluation divides by what its training did)."""
    if floor is None or dataset_stats is None or OBS_STATE not in dataset_stats:
        return dataset_stats
    state = dict(dataset_stats[OBS_STATE])
    state["std"] = torch.maximum(torch.as_tensor(state["std"], dtype=torch.float32), torch.tensor(floor))
    return {**dataset_stats, OBS_STATE: state}


def make_cotinyvla_pre_post_processors(
    config: CoTinyVLAConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """Build CoTinyVLA's pipelines.

    Pre-processing, in order:
    1. Rename observation keys (`--rename_map`).
    2. Add a batch dimension to unbatched env observations.
    3. Check the instruction (`task`).
    4. Check cameras and state; give every view a (B, T, C, H, W) frame history.
    5. Normalise state (mean/std, the std at least `state_std_floor`) and actions (min/max) with the
       dataset statistics.
    6. Move everything to the policy's device.
    7. Resize frames to `image_size` (224).
    8. Turn the frames into Qwen3.5 vision patches.

    Resizing and patching come after the device step: lerobot-train runs this pipeline in its main
    process, where on the CPU they cost 3.6x the full-size model's step on an H100 (`cotinyvla bench
    --what input`); on the GPU they are a few kernels, and half the bytes cross to it (a patch repeats
    its still image over Qwen3.5's temporal patch of 2).

    The text of the stream (instruction, markers, PLAN, THINK, paraphrase swap) is built by the policy
    (`training_stream.py`, `inference.py`): LeRobot 0.6.1's training collate drops the language columns
    that carry PLAN/THINK, and processors reloaded from a checkpoint never see the dataset, while the
    policy is handed the dataset's metadata on every `lerobot-train` path (fresh, --policy.path, --resume).

    Post-processing: unnormalise the actions, move them to the CPU.
    """
    config.resolve_feature_sizes()
    steps = make_default_policy_processor_steps(config, with_state_std_floor(dataset_stats, config.state_std_floor))
    input_steps = [
        steps.rename_observations,
        steps.add_batch_dim,
        InstructionStep(),
        FrameHistoryStep(config.camera_keys, config.frames_per_view, config.state_dim),
        steps.normalize,
        steps.to_device,
        ResizeFramesStep(config.camera_keys, config.image_size),
        VisionPatchesStep(config.camera_keys, config.backbone),
    ]
    output_steps = [steps.unnormalize, steps.to_cpu]
    return make_policy_processor_pipelines(input_steps, output_steps)
