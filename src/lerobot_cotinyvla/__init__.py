"""CoTinyVLA as a LeRobot policy: importing this package registers `--policy.type=cotinyvla` and its env types.

Subpackages: `policy/` (the LeRobot policy, its network and inference engine), `data/` (expert
demonstrations, PLAN/THINK annotation, paraphrases, CoT columns), `envs/` (every `--env.type`:
`cotinyvla_libero`, the paper's protocol, `cotinyvla_libero_robust`, the offline robustness suite,
`cotinyvla_kitchen`; LIBERO-Plus shards; the LIBERO set-up), `eval/` (what an evaluation env records:
episode records, THINK videos), `report/` (`cotinyvla report`), `bench/` (`cotinyvla bench`).
`policy/robot_run.py` checks a robot's motor names in lerobot-rollout and `cotinyvla serve`.
`reasoning.py` is the PLAN/THINK schema both the policy and the data tools speak; `closed_loop_evaluation.py`
and `quickstart.py` put the rooms together; `cli.py` wires the `cotinyvla` verbs.
"""

import os
import sys

# MuJoCo picks its OpenGL platform when it is first imported; the simulators here render offscreen, so
# headless EGL is the default unless the user chose one.
os.environ.setdefault("MUJOCO_GL", "egl")

from lerobot_cotinyvla.versions import require_tested_versions  # noqa: E402

require_tested_versions()

from lerobot_cotinyvla.data.delta_window_reads import install_column_view_reads  # noqa: E402

# Before `lerobot-train` builds its dataset: each chunk's action rows decoded alone, not with the rows' frames.
install_column_view_reads()

from lerobot_cotinyvla.envs.kitchen import CoTinyVLAKitchenEnv  # noqa: E402
from lerobot_cotinyvla.envs.libero_protocol import CoTinyVLALiberoEnv  # noqa: E402
from lerobot_cotinyvla.envs.robustness_suite import CoTinyVLARobustLiberoEnv  # noqa: E402
from lerobot_cotinyvla.policy import processor_cotinyvla  # noqa: E402, F401  (its steps a checkpoint names)
from lerobot_cotinyvla.policy.configuration_cotinyvla import CoTinyVLAConfig  # noqa: E402
from lerobot_cotinyvla.policy.robot_run import guard_rollout  # noqa: E402

# lerobot-rollout has imported `lerobot.rollout` when it imports the plugin, before it builds its inference
# engine; elsewhere the 1.5 s import is not paid (a script that builds a rollout calls guard_rollout itself).
if "lerobot.rollout.context" in sys.modules:
    guard_rollout()

__all__ = ["CoTinyVLAConfig", "CoTinyVLAKitchenEnv", "CoTinyVLALiberoEnv", "CoTinyVLARobustLiberoEnv"]
