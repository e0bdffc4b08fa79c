"""``cotinyvla tiny-backbone DIR``: a tiny random Qwen3.5 that works wherever a backbone name does.

Same classes as the real model (Qwen3_5ForConditionalGeneration, Qwen3_5Tokenizer, Qwen2VL image
processor, Qwen3VL processor), tiny sizes, built offline: the tokenizer is a byte-level BPE trained with
the `tokenizers` library on LIBERO-style text, with Qwen3.5's special tokens and a chat template that,
like Qwen3.5's, opens the assistant turn with an empty think block.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import torch
from tokenizers import Tokenizer, models, pre_tokenizers, trainers
from transformers.models.qwen2_vl import Qwen2VLImageProcessor
from transformers.models.qwen3_5 import Qwen3_5Config, Qwen3_5ForConditionalGeneration, Qwen3_5Tokenizer
from transformers.models.qwen3_vl import Qwen3VLProcessor, Qwen3VLVideoProcessor

from lerobot_cotinyvla.errors import OutputExistsError
from lerobot_cotinyvla.policy.backbone import multimodal_token_ids

QWEN3_5_SPECIAL_TOKENS = (
    "<|endoftext|>",
    "<|im_start|>",
    "<|im_end|>",
    "<|vision_start|>",
    "<|vision_end|>",
    "<|image_pad|>",
    "<|video_pad|>",
    "<think>",
    "</think>",
)

CHAT_TEMPLATE = (
    "{% for message in messages %}<|im_start|>{{ message.role }}\n"
    "{% if message.content is string %}{{ message.content }}{% else %}"
    "{% for part in message.content %}{% if part.type == 'image' %}<|vision_start|><|image_pad|><|vision_end|>"
    "{% elif part.type == 'text' %}{{ part.text }}{% endif %}{% endfor %}{% endif %}<|im_end|>\n"
    "{% endfor %}{% if add_generation_prompt %}<|im_start|>assistant\n<think>\n\n</think>\n\n{% endif %}"
)

_CORPUS = """
pick up the black bowl between the plate and the ramekin and place it on the plate
pick up the black bowl next to the ramekin and place it on the plate
pick up the black bowl on the cookie box and place it on the plate
pick up the alphabet soup and place it in the basket
pick up the cream cheese and place it in the basket
pick up the salad dressing and place it in the basket
pick up the bbq sauce and place it in the basket
pick up the ketchup and place it in the basket
pick up the tomato sauce and place it in the basket
pick up the butter and place it in the basket
pick up the milk and place it in the basket
pick up the chocolate pudding and place it in the basket
pick up the orange juice and place it in the basket
open the middle drawer of the cabinet
put the bowl on the stove
put the wine bottle on top of the cabinet
open the top drawer and put the bowl inside
put the bowl on top of the cabinet
push the plate to the front of the stove
put the cream cheese in the bowl
turn on the stove
put the bowl on the plate
put the wine bottle on the rack
put both the alphabet soup and the tomato sauce in the basket
put both the cream cheese box and the butter in the basket
turn on the stove and put the moka pot on it
put the black bowl in the bottom drawer of the cabinet and close it
put the white mug on the left plate and put the yellow and white mug on the right plate
pick up the book and place it in the back compartment of the caddy
put the yellow and white mug in the microwave and close it
Phase: step 1: approach the object
Gripper: OPEN
Gripper: CLOSED
Gripper: PARTIALLY_CLOSED
Next: move above the target
Next: lower the gripper and grasp
Next: lift and transport
Next: release the object
1. reach the bowl
2. grasp the bowl
3. lift the bowl
4. move above the plate
5. lower onto the plate
6. release
[Third frame 1] [Wrist frame 1] [Third frame 8] [Wrist frame 8] 2 3 4 5 6 7 9 0
Instruction: could you please grab the dark bowl, would you mind, I'd like you to fetch the item
"""

TINY_TEXT_CONFIG = dict(
    hidden_size=64,
    intermediate_size=128,
    num_hidden_layers=4,  # three Gated DeltaNet layers and one full-attention layer, as in Qwen3.5
    num_attention_heads=4,
    num_key_value_heads=2,
    head_dim=32,
    linear_num_key_heads=2,
    linear_num_value_heads=4,
    linear_key_head_dim=16,
    linear_value_head_dim=16,
    linear_conv_kernel_dim=4,
    full_attention_interval=4,
    max_position_embeddings=4096,
    tie_word_embeddings=True,
    rope_parameters=dict(
        rope_type="default",
        rope_theta=10_000,
        partial_rotary_factor=0.5,
        mrope_section=[3, 3, 2],
        mrope_interleaved=True,
    ),
)
TINY_VISION_CONFIG = dict(
    depth=2,
    hidden_size=32,
    intermediate_size=64,
    num_heads=2,
    patch_size=16,
    temporal_patch_size=2,
    spatial_merge_size=2,
    out_hidden_size=64,
    num_position_embeddings=256,
)


def train_tokenizer(vocab_size: int = 1024) -> Qwen3_5Tokenizer:
    """A byte-level BPE on LIBERO-style text, wrapped in Qwen3.5's own tokenizer class."""
    bpe = Tokenizer(models.BPE())
    bpe.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    trainer = trainers.BpeTrainer(
        vocab_size=vocab_size,
        special_tokens=list(QWEN3_5_SPECIAL_TOKENS),
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
        show_progress=False,
    )
    bpe.train_from_iterator(_CORPUS.strip().split("\n") * 4, trainer=trainer)
    vocab = bpe.get_vocab()
    with tempfile.TemporaryDirectory() as tmp:
        bpe.model.save(tmp)
        merge_lines = (Path(tmp) / "merges.txt").read_text().splitlines()
    merges = [tuple(line.split(" ")) for line in merge_lines if line and not line.startswith("#")]
    tokenizer = Qwen3_5Tokenizer(vocab=vocab, merges=merges)
    tokenizer.add_special_tokens({"additional_special_tokens": list(QWEN3_5_SPECIAL_TOKENS[1:])})
    tokenizer.chat_template = CHAT_TEMPLATE
    return tokenizer


def tiny_processor(tokenizer: Qwen3_5Tokenizer) -> Qwen3VLProcessor:
    # Qwen3.5's vision settings (16-px patches merged 2x2, pairs of frames), normalised to [-1, 1].
    settings = dict(
        patch_size=16,
        temporal_patch_size=2,
        merge_size=2,
        size={"shortest_edge": 32 * 32, "longest_edge": 256 * 256},
        image_mean=[0.5, 0.5, 0.5],
        image_std=[0.5, 0.5, 0.5],
    )
    image_processor = Qwen2VLImageProcessor(**settings)
    video_processor = Qwen3VLVideoProcessor(**settings)
    return Qwen3VLProcessor(
        image_processor=image_processor,
        tokenizer=tokenizer,
        video_processor=video_processor,
        chat_template=CHAT_TEMPLATE,
    )


WRITTEN_BY_US = ".cotinyvla-tiny-backbone"  # marks a folder this command wrote, so it may replace it


def write_tiny_backbone(folder: str | Path, seed: int = 0, overwrite: bool = False) -> Path:
    """Write a complete tiny Qwen3.5 checkpoint (weights, config, tokenizer, processor) into ``folder``.

    ``folder`` must be new or empty. A folder an earlier call wrote is replaced only with ``overwrite``;
    any other non-empty folder is refused, so a user's files are never deleted.
    """
    folder = Path(folder)
    if folder.exists() and (not folder.is_dir() or any(folder.iterdir())):
        if not (folder / WRITTEN_BY_US).is_file():
            raise OutputExistsError(
                f"{folder} exists and was not written by `cotinyvla tiny-backbone`; choose a new folder"
            )
        if not overwrite:
            raise OutputExistsError(f"{folder} holds a tiny backbone written earlier; pass --overwrite to replace it")
    tokenizer = train_tokenizer()
    processor = tiny_processor(tokenizer)
    config = Qwen3_5Config(
        text_config=dict(TINY_TEXT_CONFIG, vocab_size=len(tokenizer)),
        vision_config=TINY_VISION_CONFIG,
        tie_word_embeddings=True,
        **multimodal_token_ids(processor),
    )
    torch.manual_seed(seed)
    model = Qwen3_5ForConditionalGeneration(config)
    # Written beside the target and moved into place, so an interrupted run leaves no half folder.
    folder.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", dir=folder.parent))
    try:
        model.save_pretrained(staging)
        processor.save_pretrained(staging)
        (staging / WRITTEN_BY_US).write_text(f"seed {seed}\n")
        if folder.exists():
            shutil.rmtree(folder)
        staging.rename(folder)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return folder
