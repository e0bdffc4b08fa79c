"""Runs `lerobot-train` under `torchrun` and writes, per rank, what each optimizer step left.

Usage: torchrun --nproc-per-node=N tests/rank_probe.py OUT_DIR LEROBOT_TRAIN_ARGS...
After every optimizer step (lerobot-train calls the policy's `update`), rank r appends to
OUT_DIR/rank{r}.jsonl the step, a SHA-256 of every parameter's bytes and the instructions the step's
samples were trained with (the paraphrase draws). The policy code runs unchanged; the probe only
wraps two of its methods.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import torch.distributed as dist

from lerobot_cotinyvla.policy.modeling_cotinyvla import CoTinyVLAPolicy
from lerobot_cotinyvla.policy.training_stream import TrainingStreamBuilder


def install(out: Path) -> None:
    drawn: list[dict] = []
    instruction = TrainingStreamBuilder.instruction
    update = CoTinyVLAPolicy.update

    def recorded_instruction(self, task, paraphrases, sample_index, rank):
        text = instruction(self, task, paraphrases, sample_index, rank)
        drawn.append({"sample": sample_index, "rank_seen": rank, "swapped": text != task, "text": text})
        return text

    def probed_update(self):
        update(self)
        digest = hashlib.sha256()
        for _, parameter in sorted(self.named_parameters()):
            digest.update(parameter.detach().cpu().contiguous().numpy().tobytes())
        rank = dist.get_rank() if dist.is_initialized() else 0
        with (out / f"rank{rank}.jsonl").open("a") as log:
            log.write(
                json.dumps({"step": self.training_streams.step, "params": digest.hexdigest(), "draws": drawn}) + "\n"
            )
        drawn.clear()

    TrainingStreamBuilder.instruction = recorded_instruction
    CoTinyVLAPolicy.update = probed_update


if __name__ == "__main__":
    out = Path(sys.argv[1])
    out.mkdir(parents=True, exist_ok=True)
    install(out)
    from lerobot.scripts.lerobot_train import main

    sys.argv = ["lerobot-train", *sys.argv[2:]]
    main()
