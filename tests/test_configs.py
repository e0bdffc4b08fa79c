"""`configs/` documents the paper's experiments: one file per row, each a valid LeRobot config."""

from pathlib import Path

import pytest
import yaml

from lerobot_cotinyvla.envs.kitchen import KITCHEN_EPISODE_LENGTH
from lerobot_cotinyvla.envs.libero import LIBERO_SUITES, PROTOCOL_EPISODE_LENGTHS, PROTOCOL_SEED
from lerobot_cotinyvla.envs.libero_protocol import ENV_TYPE, CoTinyVLALiberoEnv
from lerobot_cotinyvla.policy.configuration_cotinyvla import CoTinyVLAConfig

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
MAIN = yaml.safe_load((CONFIGS / "policy" / "cotinyvla.yaml").read_text())["policy"]
ENV_CONFIGS = sorted(p.name for p in (CONFIGS / "env").glob("*.yaml"))

ABLATION_ROWS = {
    "ablation_no_cot_distillation.yaml": {"use_plan": False, "use_think": False},
    "ablation_no_plan_only_think.yaml": {"use_plan": False},
    "ablation_no_think_only_plan.yaml": {"use_think": False},
    "ablation_no_paraphrase_augmentation.yaml": {"paraphrase_prob": 0.0},
    "ablation_third_person_view_only.yaml": {"views": "third"},
    "ablation_wrist_view_only.yaml": {"views": "wrist"},
    "ablation_single_frame_dual_view.yaml": {"frames_per_view": 1},
    "ablation_four_frames_per_view.yaml": {"frames_per_view": 4},
}


def policy_config(name: str) -> CoTinyVLAConfig:
    fields = yaml.safe_load((CONFIGS / "policy" / name).read_text())["policy"]
    assert fields.pop("type") == "cotinyvla"
    return CoTinyVLAConfig(**{**fields, "device": "cpu"})


@pytest.mark.parametrize(("name", "difference"), ABLATION_ROWS.items())
def test_each_ablation_differs_from_the_main_model_in_its_row_only(name, difference):
    main, row = policy_config("cotinyvla.yaml"), policy_config(name)
    changed = {field: getattr(row, field) for field in vars(row) if getattr(row, field) != getattr(main, field)}
    assert changed == difference


def test_every_policy_config_is_listed():
    files = {p.name for p in (CONFIGS / "policy").glob("*.yaml")}
    assert files == set(ABLATION_ROWS) | {"cotinyvla.yaml", "full_size_random_weights.yaml", "tiny_cpu.yaml"}
    for name in files:
        policy_config(name)


def env_config(family: str, suite: str) -> dict:
    """``configs/env/{family}_{spatial,object,goal,10}.yaml`` of a LIBERO suite, as YAML reads it."""
    return yaml.safe_load((CONFIGS / "env" / f"{family}_{suite.removeprefix('libero_')}.yaml").read_text())


@pytest.mark.parametrize("suite", LIBERO_SUITES)
def test_env_configs_use_the_papers_step_budgets(suite):
    config = env_config("libero", suite)
    env = config["env"]
    assert env.pop("type") == ENV_TYPE  # episode k on init state k at any batch size
    libero = CoTinyVLALiberoEnv(**env)
    assert (libero.task, libero.episode_length) == (suite, PROTOCOL_EPISODE_LENGTHS[suite])
    # rendered at the public LIBERO datasets' (and our demos') resolution, not LeRobot's 360x360
    assert (libero.observation_height, libero.observation_width) == (256, 256)
    assert config["eval"]["n_episodes"] == 50


@pytest.mark.parametrize("suite", LIBERO_SUITES)
def test_libero_plus_configs_run_every_perturbed_task_once_on_the_papers_budget(suite):
    from lerobot.envs.configs import LiberoPlusEnvConfig

    config = env_config("libero_plus", suite)
    env = config["env"]
    assert env.pop("type") == "libero_plus"
    libero_plus = LiberoPlusEnvConfig(**env)
    budget = PROTOCOL_EPISODE_LENGTHS[suite]
    assert (libero_plus.task, libero_plus.episode_length, libero_plus.task_ids) == (suite, budget, None)
    assert config["eval"]["n_episodes"] == 1


@pytest.mark.parametrize("suite", LIBERO_SUITES)
def test_robustness_configs_run_every_cell_of_the_offline_suite_on_the_papers_budget(suite):
    from lerobot_cotinyvla.envs.robustness_suite import ENV_TYPE as ROBUST_ENV_TYPE
    from lerobot_cotinyvla.envs.robustness_suite import CoTinyVLARobustLiberoEnv

    config = env_config("robustness", suite)
    env = config["env"]
    assert env.pop("type") == ROBUST_ENV_TYPE
    robust = CoTinyVLARobustLiberoEnv(**env)
    groups = [group for group, *_ in robust.task_groups()]
    assert len(groups) == 1 + 7 * 5 and groups[0] == f"{suite}@stock-0"
    assert robust.task == ",".join(groups)  # the task groups LeRobot's make_env runs
    assert robust.episode_length == PROTOCOL_EPISODE_LENGTHS[suite]
    assert (robust.observation_height, robust.observation_width) == (256, 256)
    assert config["eval"]["n_episodes"] == 10


@pytest.mark.parametrize("name", ENV_CONFIGS)
def test_every_env_config_evaluates_with_the_protocol_seed(name):
    """The seed the docs promise and `cotinyvla demos` records with: a checkpoint evaluated on the init states
    it was trained on then sees the scenes it was trained on (`envs.libero.episode_seed`)."""
    assert yaml.safe_load((CONFIGS / "env" / name).read_text())["seed"] == PROTOCOL_SEED


def test_the_kitchen_config_runs_the_envs_own_budget():
    """`envs.kitchen`'s budget, the config's and the one FrankaKitchen-v1 is registered with agree."""
    import gymnasium
    import gymnasium_robotics  # noqa: F401  (registers FrankaKitchen-v1)

    config = yaml.safe_load((CONFIGS / "env" / "kitchen.yaml").read_text())
    registered = gymnasium.spec("FrankaKitchen-v1").max_episode_steps
    assert config["env"]["episode_length"] == KITCHEN_EPISODE_LENGTH == registered


@pytest.mark.parametrize("name", [name for name in ENV_CONFIGS if name != "kitchen.yaml"])
def test_lerobot_evals_parser_reads_each_libero_env_config_into_an_env_lerobot_0_7_builds(name):
    """What `lerobot-eval --config_path=configs/env/NAME` parses (LeRobot's `EvalPipelineConfig`), with the
    simulator its `make_env` builds from `sim_settings()`: this package's folder through `envhub`, or LeRobot's
    `libero_plus` integration."""
    import draccus
    from lerobot.configs.eval import EvalPipelineConfig

    from lerobot_cotinyvla.envs.libero_protocol import LIBERO_SIM_DIR

    raw = yaml.safe_load((CONFIGS / "env" / name).read_text())
    config = draccus.parse(config_class=EvalPipelineConfig, config_path=CONFIGS / "env" / name, args=[])
    assert config.env.type == raw["env"]["type"] and config.seed == raw["seed"]
    assert config.eval.n_episodes == raw["eval"]["n_episodes"] and config.eval.batch_size == 1
    settings = config.env.sim_settings()
    if raw["env"]["type"] == "libero_plus":
        assert settings["type"] == "libero_plus" and settings["kwargs"]["is_libero_plus"]
    else:
        assert not config.eval.use_async_envs  # records join the policy's chunks in lerobot-eval's process
        assert settings["type"] == "envhub" and settings["kwargs"]["hub_path"] == str(LIBERO_SIM_DIR)
        assert (LIBERO_SIM_DIR / "env.py").is_file()


def test_the_tiny_cpu_config_is_the_quickstarts_preset():
    """configs/policy/tiny_cpu.yaml is what `cotinyvla quickstart` trains with: the two must not drift."""
    from lerobot_cotinyvla.quickstart import CPU_PRESET

    config = yaml.safe_load((CONFIGS / "policy" / "tiny_cpu.yaml").read_text())
    for name, value in CPU_PRESET.items():
        entry = config
        for key in name.split("."):
            entry = entry[key]
        assert entry == yaml.safe_load(str(value)), name  # the command line's text, read as YAML reads it
    assert config["batch_size"] == 8 and config["policy"]["image_size"] == 64


@pytest.mark.parametrize("name", sorted(p.name for p in (CONFIGS / "policy").glob("*.yaml")))
def test_each_policy_config_trains_in_its_policys_dtype(name):
    """lerobot-train computes in `--accelerator.mixed_precision`'s dtype, which LeRobot no longer derives
    from `policy.dtype`: a bfloat16 row sets both (the policy refuses a step in another dtype)."""
    import draccus
    from lerobot.configs.train import TrainPipelineConfig

    from lerobot_cotinyvla.policy.configuration_cotinyvla import MIXED_PRECISION

    config = draccus.parse(TrainPipelineConfig, str(CONFIGS / "policy" / name), args=["--dataset.repo_id=local/x"])
    assert config.accelerator.mixed_precision == MIXED_PRECISION[config.policy.dtype]
