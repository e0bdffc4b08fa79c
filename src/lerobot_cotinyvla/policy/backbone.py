"""Loading the Qwen3.5 backbone and its processor, and the architecture presets.

The backbone is named like any transformers checkpoint (a Hub id such as ``Qwen/Qwen3.5-0.8B`` or a
local folder, e.g. one written by ``cotinyvla tiny-backbone``). A policy checkpoint carries the
backbone's config and processor in its own ``backbone/`` folder, so reloading a checkpoint builds the
architecture from there and never fetches the base weights again.
"""

from __future__ import annotations

from pathlib import Path

import torch
from transformers import AutoConfig, AutoProcessor, ProcessorMixin
from transformers.models.qwen3_5 import Qwen3_5Config, Qwen3_5ForConditionalGeneration

from lerobot_cotinyvla.errors import InputError
from lerobot_cotinyvla.policy.kernels.short_query_attention import use_short_query_attention
from lerobot_cotinyvla.reasoning import REASONING_SPECIAL_TOKENS

QWEN3_5_MODEL_TYPE = "qwen3_5"
FULL_SIZE_ARCHITECTURE = "qwen3.5-0.8b"


def qwen3_5_0_8b_text_and_vision() -> tuple[dict, dict]:
    """Architecture of Qwen/Qwen3.5-0.8B (its config.json; see README, 'Full-size architecture')."""
    text = dict(
        vocab_size=248320,
        hidden_size=1024,
        intermediate_size=3584,
        num_hidden_layers=24,
        num_attention_heads=8,
        num_key_value_heads=2,
        head_dim=256,
        linear_num_key_heads=16,
        linear_num_value_heads=16,
        linear_key_head_dim=128,
        linear_value_head_dim=128,
        linear_conv_kernel_dim=4,
        full_attention_interval=4,
        tie_word_embeddings=True,
        max_position_embeddings=262144,
        rms_norm_eps=1e-6,
        rope_parameters=dict(
            rope_type="default",
            rope_theta=10_000_000,
            partial_rotary_factor=0.25,
            mrope_section=[11, 11, 10],
            mrope_interleaved=True,
        ),
    )
    vision = dict(
        depth=12,
        hidden_size=768,
        intermediate_size=3072,
        num_heads=12,
        patch_size=16,
        temporal_patch_size=2,
        spatial_merge_size=2,
        out_hidden_size=1024,
        num_position_embeddings=2304,
    )
    return text, vision


def full_size_config(token_ids: dict[str, int]) -> Qwen3_5Config:
    """Qwen3.5-0.8B's architecture with the multimodal token ids of the tokenizer in use."""
    text, vision = qwen3_5_0_8b_text_and_vision()
    return Qwen3_5Config(text_config=text, vision_config=vision, tie_word_embeddings=True, **token_ids)


def check_is_qwen3_5(name_or_path: str) -> Qwen3_5Config:
    """The backbone's config, or a clear error when the folder or id is not a Qwen3.5 model."""
    path = Path(name_or_path)
    if path.exists() and not (path / "config.json").is_file():
        raise InputError(
            f"backbone: '{name_or_path}' is a folder without config.json; expected a Qwen3.5 checkpoint "
            "folder (config.json with model_type 'qwen3_5', weights, tokenizer and processor files), "
            "e.g. one written by `cotinyvla tiny-backbone DIR`."
        )
    try:
        config = AutoConfig.from_pretrained(name_or_path)
    except (OSError, ValueError) as e:
        raise InputError(f"backbone: could not read a transformers config from '{name_or_path}': {e}") from e
    if config.model_type != QWEN3_5_MODEL_TYPE:
        raise InputError(
            f"backbone: '{name_or_path}' is a '{config.model_type}' model; CoTinyVLA needs a Qwen3.5 "
            f"vision-language model (model_type '{QWEN3_5_MODEL_TYPE}', Qwen3_5ForConditionalGeneration)."
        )
    return config


def load_processor(name_or_path: str | Path) -> ProcessorMixin:
    processor = AutoProcessor.from_pretrained(str(name_or_path))
    if not hasattr(processor, "image_processor") or not hasattr(processor, "tokenizer"):
        raise InputError(f"backbone: '{name_or_path}' has no image processor and tokenizer (processor files)")
    return processor


def multimodal_token_ids(processor: ProcessorMixin) -> dict[str, int]:
    """The ids of Qwen3.5's image and video tokens in a processor's tokenizer, as Qwen3_5Config takes them."""
    tokenizer = processor.tokenizer
    return {
        "image_token_id": tokenizer.convert_tokens_to_ids("<|image_pad|>"),
        "video_token_id": tokenizer.convert_tokens_to_ids("<|video_pad|>"),
        "vision_start_token_id": tokenizer.convert_tokens_to_ids("<|vision_start|>"),
        "vision_end_token_id": tokenizer.convert_tokens_to_ids("<|vision_end|>"),
    }


def add_reasoning_tokens(processor: ProcessorMixin) -> int:
    """Add the PLAN/THINK delimiters, proprio and action-query tokens; returns the new vocabulary size."""
    processor.tokenizer.add_special_tokens(
        {"additional_special_tokens": list(REASONING_SPECIAL_TOKENS)}, replace_extra_special_tokens=False
    )
    return len(processor.tokenizer)


def build_backbone(
    name_or_path: str,
    *,
    load_weights: bool,
    architecture: str | None = None,
    dtype: torch.dtype = torch.float32,
) -> tuple[Qwen3_5ForConditionalGeneration, ProcessorMixin]:
    """The language-vision model and its processor, with the reasoning tokens in the vocabulary.

    ``load_weights`` loads the pretrained weights of ``name_or_path``; otherwise the weights are random
    (a policy checkpoint loads its own right after). ``architecture='qwen3.5-0.8b'`` builds the
    full-size architecture with random weights around the processor of ``name_or_path``.
    """
    processor = load_processor(name_or_path)
    if architecture == FULL_SIZE_ARCHITECTURE:
        config = full_size_config(multimodal_token_ids(processor))
        load_weights = False
    elif architecture is None:
        config = check_is_qwen3_5(name_or_path)
    else:
        raise InputError(f"backbone_architecture: expected None or '{FULL_SIZE_ARCHITECTURE}', got {architecture!r}")

    if load_weights:
        model = Qwen3_5ForConditionalGeneration.from_pretrained(name_or_path, dtype=dtype)
    else:
        model = Qwen3_5ForConditionalGeneration(config).to(dtype)

    vocab_size = add_reasoning_tokens(processor)
    if model.get_input_embeddings().num_embeddings < vocab_size:
        model.resize_token_embeddings(vocab_size, mean_resizing=False)
    return model, processor


def save_backbone_files(model: Qwen3_5ForConditionalGeneration, processor: ProcessorMixin, folder: Path) -> None:
    """Write the architecture (no weights) and the processor with the added tokens into ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    model.config.save_pretrained(folder)
    processor.save_pretrained(folder)


def set_attention_implementation(model: Qwen3_5ForConditionalGeneration, name: str) -> None:
    """Apply `CoTinyVLAConfig.attn_implementation`; an implementation this machine lacks names the field."""
    if name == "short_query":
        use_short_query_attention(model)
        return
    try:
        model.set_attn_implementation(name)
    except (ImportError, ValueError) as e:
        raise InputError(
            f"attn_implementation={name!r} is not available here ({e}); "
            "--policy.attn_implementation=short_query or sdpa runs anywhere"
        ) from e
