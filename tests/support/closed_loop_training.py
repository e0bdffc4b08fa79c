"""The closed-loop tests' recording, labels and `lerobot-train` run, in the caller's process or beside a pytest run.

The two-task test trains for minutes on one compute thread (`quickstart.run_training` sets it), while the tests
before it keep about one of the two cores busy. `tests/conftest.py` therefore starts its recording and training
in a process of its own when the run begins (`TrainingInBackground`) and moves the test to the end of the run;
the test then checks and evaluates the checkpoint. Run alone (`python -m tests.support.closed_loop_training OUT
BACKBONE`), this module records and trains the two-task setting into OUT.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

from lerobot_cotinyvla.data.annotate import annotate, rule_labeller
from lerobot_cotinyvla.data.demos import record_demos
from lerobot_cotinyvla.data.paraphrase import libero_instructions, paraphrases_for
from lerobot_cotinyvla.quickstart import (
    QUICKSTART_EXPERT,
    QUICKSTART_SUITE,
    QUICKSTART_TASK_IDS,
    run_training,
    train_command,
)

REPOSITORY = Path(__file__).resolve().parents[2]
IMAGE_SIZE = 64
# The quickstart's tasks and training: two init states per task, 3600 steps.
TWO_TASKS = dict(suite=QUICKSTART_SUITE, task_ids=QUICKSTART_TASK_IDS, init_states=2, steps=3600)


def trained_outputs(out: Path) -> tuple[Path, Path]:
    """Where `record_label_and_train` into ``out`` leaves the dataset and the last checkpoint."""
    return out / "dataset", out / "train" / "checkpoints" / "last" / "pretrained_model"


def record_label_and_train(
    out: Path,
    backbone: Path,
    suite: str,
    task_ids: tuple[int, ...],
    init_states: int,
    steps: int,
    train_flags: tuple[str, ...] = (),
) -> tuple[Path, Path]:
    """Record each task's demonstrations from its first ``init_states`` init states (two DART repeats each, the
    quickstart's expert, the fast renderer), label them, train; returns the dataset and the last checkpoint."""
    dataset, checkpoint = trained_outputs(out)
    demos = record_demos(
        dataset,
        [(suite, task_id) for task_id in task_ids],
        episodes_per_task=init_states,
        max_steps=250,
        image_size=IMAGE_SIZE,
        noisy_repeats=2,
        expert=QUICKSTART_EXPERT,
        fast_render=True,
    )
    solved = {demo.task_id for demo in demos if demo.success}
    if solved != set(task_ids):
        raise RuntimeError(f"the expert solved tasks {sorted(solved)} of {list(task_ids)}")
    annotate(
        dataset,
        rule_labeller(every_chunk=True),
        paraphrases=lambda task: paraphrases_for(task, seed=42),
        known_instructions=set(libero_instructions()),
    )
    command = [*train_command(backbone, dataset, out / "train", steps, 8, IMAGE_SIZE), *train_flags]
    run_training(command, out / "train.log")
    return dataset, checkpoint


class TrainingInBackground:
    """`record_label_and_train` of the two-task setting in a process started now; `result` waits for it."""

    def __init__(self, out: Path, backbone: Path):
        self.out, self.log = out, out / "background.log"
        with self.log.open("w") as log:
            self.process = subprocess.Popen(
                [sys.executable, "-m", __name__, str(out), str(backbone)],
                cwd=REPOSITORY,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,  # one process group with its recording workers and lerobot-train
            )

    def result(self) -> tuple[Path, Path]:
        """The dataset and checkpoint once the process has ended; an AssertionError with its log if it failed."""
        if self.process.wait() != 0:
            raise AssertionError(f"recording or training failed (exit {self.process.returncode}):\n{self.tail()}")
        return trained_outputs(self.out)

    def tail(self) -> str:
        lines = self.log.read_text(errors="replace").splitlines()
        train_log = self.out / "train.log"
        if train_log.is_file():
            lines += train_log.read_text(errors="replace").splitlines()
        return "\n".join(lines[-60:])

    def stop(self) -> None:
        """End the process if the run ends before the test waited for it."""
        if self.process.poll() is None:
            os.killpg(self.process.pid, signal.SIGKILL)
            self.process.wait()


if __name__ == "__main__":
    record_label_and_train(Path(sys.argv[1]), Path(sys.argv[2]), **TWO_TASKS)
