"""`--env.type=cotinyvla_libero_robust` in the real LIBERO simulator: each axis changes what it should and only that,
grows with the level, is reproducible by seed, level 0 is the stock env; and a real lerobot-eval run over two axes
that `cotinyvla report` turns into the per-axis table."""

from __future__ import annotations

import json
import os
from pathlib import Path

import mujoco
import numpy as np
import pytest
from rapidfuzz.distance import Levenshtein

from lerobot_cotinyvla.envs.libero import prepare_libero
from lerobot_cotinyvla.envs.libero_plus import AXES
from lerobot_cotinyvla.envs.libero_protocol import CoTinyVLALiberoEnv
from lerobot_cotinyvla.envs.perturbations import CONTROL, STOCK, Cell
from lerobot_cotinyvla.envs.robustness_suite import CoTinyVLARobustLiberoEnv, asset_textures
from lerobot_cotinyvla.eval.episode_records import read_records
from lerobot_cotinyvla.report.files import report_markdown
from lerobot_cotinyvla.report.report import build_report
from lerobot_cotinyvla.report.runs import OFFLINE_SUITE
from tests.support.cli_runs import run_lerobot_eval

pytestmark = pytest.mark.skipif(
    "COTINYVLA_LIBERO_ASSETS" not in os.environ, reason="needs the offline LIBERO assets (../shared/libero-assets)"
)
SEED = 7
FRAME = dict(task="libero_spatial", task_ids=[0], episode_length=20, observation_height=64, observation_width=64)


def sub_env(config):
    """The single sub-env of a one-task, one-cell config."""
    prepare_libero()
    (tasks,) = config.vector_envs(n_envs=1).values()
    return tasks[0].envs[0]


def episode_zero(env, cell: Cell | None = None, seed: int = SEED) -> dict:
    """Reset ``env`` to episode 0 (init state 0, the episode seed of ``seed``) in ``cell``; what the policy and the
    simulation see (the frames upright)."""
    if cell is not None:
        env.cell = cell
    env.rollouts = 0
    observation, _ = env.reset(seed=seed)
    model = env._env.sim.model._model
    free = [model.jnt_qposadr[j] for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
    state = env._env.sim.get_state().flatten()
    joints = 1 + np.asarray(env._env.robots[0]._ref_joint_pos_indexes)  # the arm's qpos in the state
    return {
        "third": observation["pixels"]["image"].astype(float),
        "wrist": observation["pixels"]["image2"].astype(float),
        "joints": state[joints],
        "objects": np.stack([state[1 + a : 4 + a] for a in free]),
        "state": state,
        "instruction": env.task_description,
        "applied": dict(env.applied) if hasattr(env, "applied") else {},
    }


@pytest.fixture(scope="module")
def stock():
    env = sub_env(CoTinyVLARobustLiberoEnv(**FRAME, axis="camera", level="0"))
    try:
        yield episode_zero(env)
    finally:
        env.close()


def test_level_zero_is_the_stock_env(stock):
    env = sub_env(CoTinyVLALiberoEnv(**FRAME))
    try:
        plain = episode_zero(env)
    finally:
        env.close()
    for key in ("third", "wrist", "state"):
        np.testing.assert_array_equal(stock[key], plain[key])
    assert stock["instruction"] == plain["instruction"]


def mean_change(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).mean())


# Per axis: the quantity it must change (as a size) and the ones it must leave alone.
def changed(axis: str, seen: dict, stock: dict) -> float:
    if axis in ("camera", "noise"):
        return mean_change(seen["third"], stock["third"])
    if axis in ("light", "background"):
        return mean_change(seen["third"], stock["third"]) + mean_change(seen["wrist"], stock["wrist"])
    if axis == "robot":
        return float(np.abs(seen["joints"] - stock["joints"]).max())
    if axis == "layout":
        return float(np.abs(seen["objects"][:, :2] - stock["objects"][:, :2]).max())
    return float(Levenshtein.distance(seen["instruction"].split(), stock["instruction"].split()))  # words edited


def assert_only_its_own_change(axis: str, seen: dict, stock: dict) -> None:
    if axis != "language":
        assert seen["instruction"] == stock["instruction"]
    if axis in ("camera", "light", "background", "noise", "language"):
        np.testing.assert_array_equal(seen["state"], stock["state"])  # the simulation is the stock one
    if axis in ("language",):
        np.testing.assert_array_equal(seen["third"], stock["third"])
        np.testing.assert_array_equal(seen["wrist"], stock["wrist"])
    if axis == "noise":
        np.testing.assert_array_equal(seen["wrist"], stock["wrist"])  # the third-person camera only
    if axis == "camera":  # rendered again after the move: equal up to the renderer's last bit
        assert mean_change(seen["wrist"], stock["wrist"]) < 0.1
    if axis == "robot":
        np.testing.assert_allclose(seen["objects"], stock["objects"], atol=1e-3)
    if axis == "layout":
        np.testing.assert_allclose(seen["joints"], stock["joints"], atol=1e-4)


@pytest.mark.parametrize("axis", ["camera", "robot", "language", "light", "background", "noise", "layout"])
def test_each_axis_changes_what_it_should_and_only_that_and_grows_with_the_level(stock, axis):
    env = sub_env(CoTinyVLARobustLiberoEnv(**FRAME, axis=axis, level="1"))
    try:
        sizes = []
        for level in (1, 5):
            seen = episode_zero(env, Cell(axis, level))
            assert_only_its_own_change(axis, seen, stock)
            sizes.append(changed(axis, seen, stock))
        assert 0 < sizes[0] < sizes[1], sizes
        if axis == "background":
            # The libero_spatial scene's own floor, wall and table textures (its arena XML).
            stock_files = {"light-gray-floor-tile.png", "light-gray-plaster.png", "martin_novak_wood_table.png"}
            textures = set(seen["applied"]["textures"].values())
            assert textures <= {p.name for p in asset_textures()} and not textures & stock_files
        if axis in ("noise", "layout"):  # the axes that draw inside the simulation: same seed, same episode
            again = episode_zero(env, Cell(axis, 5))
            for key in ("third", "wrist", "state"):
                np.testing.assert_array_equal(again[key], seen[key])
            other = episode_zero(env, Cell(axis, 5), seed=SEED + 1)
            assert changed(axis, other, seen) > 0
    finally:
        env.close()


def test_noise_is_drawn_per_step_and_the_same_when_a_frame_is_rendered_again():
    env = sub_env(CoTinyVLARobustLiberoEnv(**FRAME, axis="noise", level="3"))
    try:
        first = episode_zero(env)["third"]
        observation, *_ = env.step(np.zeros(7, dtype=np.float32))
        third = observation["pixels"]["image"]
        assert mean_change(third.astype(float), first) > 1  # new noise at the new step
        # The frame rendered again (render()) has the same noise.
        np.testing.assert_array_equal(env.render(), third)
    finally:
        env.close()


def test_soft_resets_are_refused():
    with pytest.raises(ValueError, match="hard_reset: .*expected true"):
        CoTinyVLARobustLiberoEnv(**FRAME, axis="camera", level="1", hard_reset=False)


def robust_eval(checkpoint: Path, out: Path, axis: str, level: str) -> dict:
    """lerobot-eval of ``checkpoint`` over the cells of ``axis`` x ``level`` on libero_spatial task 0: its
    eval_info.json."""
    prepare_libero()
    flags = [
        f"--policy.path={checkpoint}",
        "--policy.device=cpu",
        "--env.type=cotinyvla_libero_robust",
        "--env.task=libero_spatial",
        "--env.task_ids=[0]",
        f"--env.axis={axis}",
        f"--env.level={level}",
        "--env.episode_length=4",
        "--env.observation_height=96",
        "--env.observation_width=96",
        f"--env.records_dir={out / 'records'}",
        "--env.think_videos=none",
        "--eval.n_episodes=1",
        "--eval.batch_size=1",
        f"--output_dir={out}",
    ]
    run_lerobot_eval(flags)
    return json.loads((out / "eval_info.json").read_text())


def test_lerobot_eval_runs_two_axes_and_the_report_tables_them(libero_policy, tmp_path):
    *_, folder = libero_policy
    out = tmp_path / "eval"
    info = robust_eval(folder, out, "camera,language", "0,4")
    groups = ["libero_spatial@stock-0", "libero_spatial@camera-4", "libero_spatial@language-4"]
    assert sorted(info["per_group"]) == sorted(groups)
    records = {r["suite"]: r for r in read_records(out / "records" / "episodes.jsonl")}
    assert sorted(records) == sorted(groups)
    assert records["libero_spatial@camera-4"]["perturbation"]["axis"] == "camera"
    assert records["libero_spatial@camera-4"]["perturbation"]["turn_deg"] == 8.0
    language = records["libero_spatial@language-4"]
    assert language["task"] == language["perturbation"]["instruction"] != records["libero_spatial@stock-0"]["task"]
    assert all(
        r["init_state"] == 0 and r["seed"] == records["libero_spatial@stock-0"]["seed"] for r in records.values()
    )

    report = build_report([str(out)])
    cells = {(row.axis, row.level): row for row in report.axes}
    assert {row.benchmark for row in report.axes} == {OFFLINE_SUITE} and not report.plus_margins
    assert set(cells) == {
        (STOCK, 0),
        ("camera", None),
        ("camera", 4),
        ("language", None),
        ("language", 4),
        ("total", None),
    }
    assert cells[STOCK, 0].episodes == 1 and cells["total", None].episodes == 2
    markdown = report_markdown(report)
    assert "## Offline robustness suite" in markdown and "not LIBERO-Plus numbers" in markdown
    assert CONTROL.task_group("libero_spatial") in markdown  # lerobot-eval's per-cell rows in the suite table


def test_the_picture_grid_shows_each_cells_first_frame_and_never_replaces_a_file(tmp_path):
    from lerobot_cotinyvla.envs.robustness_grid import cell_frames, write_robustness_grid

    frames = cell_frames("libero_spatial", 0, ("noise",), (2,), size=48)
    assert set(frames) == {CONTROL, Cell("noise", 2)}
    (stock, text), (noisy, noisy_text) = frames[CONTROL], frames[Cell("noise", 2)]
    assert stock.shape == (48, 48, 3) and text == noisy_text and mean_change(noisy.astype(float), stock) > 1
    mine = tmp_path / "grid.png"
    mine.write_bytes(b"the user's picture")
    with pytest.raises(FileExistsError, match="grid.png exists"):
        write_robustness_grid(mine, axes="noise", levels="2", size=48)
    assert mine.read_bytes() == b"the user's picture"
    with pytest.raises(ValueError, match="--levels: expected a comma list of levels 1-5"):
        write_robustness_grid(tmp_path / "other.png", levels="0,6")
    with pytest.raises(ValueError, match="--axes: expected 'all' or a comma list"):
        write_robustness_grid(tmp_path / "other.png", axes="camera,sound")


@pytest.mark.slow
def test_lerobot_eval_runs_all_36_cells_and_the_report_has_every_one(libero_policy, tmp_path):
    *_, folder = libero_policy
    robust_eval(folder, tmp_path / "eval", "all", "all")
    report = build_report([str(tmp_path / "eval")])
    cells = {(row.axis, row.level) for row in report.axes}
    assert (STOCK, 0) in cells and {(axis, level) for axis in AXES for level in range(1, 6)} <= cells
