"""The default-run closed-loop test measured: its body at other `lerobot-train` seeds, and its breaks.

`tests/test_closed_loop.py`'s two-task test trains at lerobot-train's default seed. Another CPU's rounding acts
like another seed, so the test is judged across seeds; each break must fail it
(docs/closed_loop_test.md, rows in benchmarks/results/training_runs_cpu.json):

    PYTHONPATH=. .venv/bin/python benchmarks/closed_loop_test_runs.py seed 1 OUT  # the test body, --seed=1
    PYTHONPATH=. .venv/bin/python benchmarks/closed_loop_test_runs.py break orientation OUT    # on OUT's recording
    PYTHONPATH=. .venv/bin/python benchmarks/closed_loop_test_runs.py break chunk_order OUT    # on OUT's checkpoint
    PYTHONPATH=. .venv/bin/python benchmarks/closed_loop_test_runs.py break unnormalisation OUT

A break runs the test's own check on a seed run's folder with the break patched in: the env's observation turned
180 degrees (LeRobot's turn undone) for the first-frames check, each chunk reversed for the chunk-order check,
the unnormaliser removed from a copy of the saved postprocessor for the two lerobot-eval episodes. The fourth
break, the instruction removed, changes what the model is trained on (`PromptLayout.episode_prefix`): it is run
by editing that method and running the test.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import numpy as np

import tests.conftest  # noqa: F401  (the offline settings and LIBERO assets the tests use)
import tests.test_closed_loop as closed_loop
from lerobot_cotinyvla.envs import libero_protocol
from lerobot_cotinyvla.policy.inference.engine import ClosedLoopEngine
from lerobot_cotinyvla.policy.tiny_backbone import write_tiny_backbone
from tests.support.closed_loop_training import TWO_TASKS, record_label_and_train

TASKS, START, SUITE = closed_loop.QUICKSTART_TASK_IDS, closed_loop.QUICKSTART_TASK_IDS[0], closed_loop.QUICKSTART_SUITE


def run_seed(seed: int, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    backbone = write_tiny_backbone(out / "backbone", overwrite=True)
    trained = record_label_and_train(out, backbone, **TWO_TASKS, train_flags=(f"--seed={seed}",))
    try:
        closed_loop.does_what_each_instruction_says(*trained, out)
        print(f"seed {seed}: passed")
    except AssertionError as failure:
        print(f"seed {seed}: failed: {failure}")


def turned_observation(raw: dict, upright=libero_protocol.lerobot_observation) -> dict:
    return {k: np.ascontiguousarray(v[::-1, ::-1]) if "images" in k else v for k, v in upright(raw).items()}


def run_break(name: str, out: Path) -> None:
    dataset, checkpoint = out / "dataset", out / "train" / "checkpoints" / "last" / "pretrained_model"
    if name == "orientation":
        libero_protocol.lerobot_observation = turned_observation
        seen, recorded = closed_loop.first_frames_seen_in_lerobot_eval(dataset, SUITE, TASKS[0])
        for camera, frame in seen.items():
            print(f"orientation: {camera} {(frame - recorded[camera]).abs().mean():.3f} off the recording's")
    elif name == "chunk_order":
        chunk = ClosedLoopEngine.chunk
        ClosedLoopEngine.chunk = lambda self, *args: chunk(self, *args)[: self.config.n_action_steps].flip(0)
        executed, recorded, steps = closed_loop.executed_on_the_demonstration(checkpoint, dataset)
        n = len(executed) // steps * steps
        reversed_chunks = executed[:n].reshape(-1, steps, 7).flip(1).reshape(n, 7)
        in_order, back = (executed[:n] - recorded[:n]).abs().mean(), (reversed_chunks - recorded[:n]).abs().mean()
        print(f"chunk order: L1 {in_order:.4f} in the executed order, {back:.4f} reversed")
    else:
        broken = out / "checkpoint_without_unnormaliser"
        shutil.copytree(checkpoint, broken)
        postprocessor = broken / "policy_postprocessor.json"
        config = json.loads(postprocessor.read_text())
        config["steps"] = [step for step in config["steps"] if "unnormalizer" not in step.get("registry_name", "")]
        postprocessor.write_text(json.dumps(config, indent=2))
        flags = (f"--env.task_ids=[{','.join(map(str, TASKS))}]", f"--env.init_states_from=[{START},{START}]")
        for record in closed_loop.evaluate(broken, SUITE, out / "eval_without_unnormaliser", *flags):
            print(f"unnormalisation: {record['task']!r} solved={record['success']} in {record['steps']} steps")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", choices=["seed", "break"])
    parser.add_argument("value", help="a lerobot-train seed, or orientation, chunk_order or unnormalisation")
    parser.add_argument("out", type=Path, help="the seed run's folder")
    args = parser.parse_args()
    if args.what == "seed":
        run_seed(int(args.value), args.out)
    elif args.value in ("orientation", "chunk_order", "unnormalisation"):
        run_break(args.value, args.out)
    else:
        parser.error(f"break: expected orientation, chunk_order or unnormalisation, got {args.value!r}")


if __name__ == "__main__":
    main()
