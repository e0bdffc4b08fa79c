"""The offline suite's perturbations, one axis at a time, on small MuJoCo models built here (the simulator suite is
test_robustness_suite.py): each changes what it names by the stated amount, scales with the level, and is
reproducible by seed."""

import mujoco
import numpy as np
import pytest
from PIL import Image

from lerobot_cotinyvla.data.paraphrase import VERBS, is_executable, libero_instructions, paraphrase_set, words
from lerobot_cotinyvla.envs.held_out_language import HELD_OUT_VERBS, rewrite_instruction
from lerobot_cotinyvla.envs.libero_plus import AXES
from lerobot_cotinyvla.envs.perturbations import (
    CAMERA_SHIFT_M,
    CAMERA_TURN_DEG,
    CONTROL,
    JOINT_OFFSET_RAD,
    LIGHT_TURN_DEG,
    OBJECT_SHIFT_M,
    Cell,
    background_materials,
    corrupt_image,
    episode_generator,
    move_camera,
    offset_joints,
    parse_cells,
    parse_task_group,
    relight,
    retexture,
    shift_objects,
)

SCENE = """
<mujoco>
  <asset>
    <texture name="floor_tex" type="2d" builtin="checker" width="8" height="8" rgb1="1 1 1" rgb2="0 0 0"/>
    <texture name="box_tex" type="cube" builtin="flat" width="4" height="4" rgb1="0.5 0.5 0.5"/>
    <material name="floor" texture="floor_tex"/>
    <material name="cup_1_body" texture="box_tex"/>
  </asset>
  <worldbody>
    <light name="key" directional="true" dir="0 0 -1" diffuse="0.6 0.6 0.6"/>
    <light name="fill" directional="true" dir="0 -0.6 -0.8" diffuse="0.4 0.4 0.4"/>
    <camera name="agentview" pos="0.5 0 1" quat="1 0 0 0"/>
    <geom type="plane" size="1 1 0.1" material="floor"/>
    <body name="cup_1" pos="0 0 0.1"><freejoint/><geom type="box" size="0.02 0.02 0.02" material="cup_1_body"/></body>
  </worldbody>
</mujoco>
"""


@pytest.fixture
def model():
    return mujoco.MjModel.from_xml_string(SCENE)


def rng(seed: int = 7, axis: str = "camera") -> np.random.Generator:
    return episode_generator(seed, axis)


def quaternion_angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.rad2deg(2 * np.arccos(min(1.0, abs(float(np.dot(a, b)))))))


def test_cells_come_from_the_axis_and_level_fields_and_name_their_task_groups():
    every = parse_cells("all", "all")
    assert every[0] == CONTROL and len(every) == 1 + 7 * 5 and {c.axis for c in every[1:]} == set(AXES)
    assert parse_cells("camera, noise", "4,0") == [CONTROL, Cell("camera", 4), Cell("noise", 4)]
    for cell in every:
        assert parse_task_group(cell.task_group("libero_10")) == ("libero_10", cell)
    assert parse_task_group("libero_spatial") is None
    with pytest.raises(ValueError, match="axis: expected 'all' or a comma list"):
        parse_cells("camra", "3")
    for level in ("6", "three", ""):
        with pytest.raises(ValueError, match="level: expected 'all' or a comma list of levels 0-5"):
            parse_cells("camera", level)
    with pytest.raises(ValueError, match="task group 'libero_spatial@camera-7'"):
        parse_task_group("libero_spatial@camera-7")


@pytest.fixture(scope="module")
def instructions():
    return libero_instructions()


def test_language_rewrites_are_held_out_from_the_training_paraphrases_and_keep_every_object(instructions):
    training = {p for paraphrases in paraphrase_set(instructions).values() for p in paraphrases}
    training_verbs = {imperative for options in VERBS.values() for imperative, _ in options}
    assert not training_verbs & {verb for options in HELD_OUT_VERBS.values() for verb in options}
    for base in instructions:
        for seed in range(4):
            lengths = []
            for level in range(1, 6):
                rewrite = rewrite_instruction(base, level, rng(seed, "language"))
                assert rewrite not in training and rewrite != base and is_executable(base, rewrite), rewrite
                lengths.append(len(words(rewrite)))
            assert lengths == sorted(set(lengths)), (base, lengths)  # every level adds words
    assert rewrite_instruction(instructions[0], 0, rng()) == instructions[0]
    texts = {rewrite_instruction(instructions[0], 5, rng(seed, "language")) for seed in range(6)}
    assert len(texts) > 1 and texts == {rewrite_instruction(instructions[0], 5, rng(s, "language")) for s in range(6)}


def test_the_camera_moves_and_turns_by_the_levels_amount_in_one_direction_per_seed(model):
    stock_pos, stock_quat = model.cam_pos[0].copy(), model.cam_quat[0].copy()
    shifts = {}
    for level in (1, 3, 5):
        moved = mujoco.MjModel.from_xml_string(SCENE)
        move_camera(moved, "agentview", level, rng())
        shifts[level] = moved.cam_pos[0] - stock_pos
        assert np.linalg.norm(shifts[level]) == pytest.approx(CAMERA_SHIFT_M * level)
        assert quaternion_angle_deg(moved.cam_quat[0], stock_quat) == pytest.approx(CAMERA_TURN_DEG * level)
        np.testing.assert_array_equal(moved.light_dir, model.light_dir)  # the camera only
    np.testing.assert_allclose(shifts[5], 5 * shifts[1])  # the level scales one drawn direction
    other = mujoco.MjModel.from_xml_string(SCENE)
    move_camera(other, "agentview", 1, rng(seed=8))
    assert not np.allclose(other.cam_pos[0] - stock_pos, shifts[1])


def test_lights_turn_by_the_levels_angle_and_change_brightness_and_colour(model):
    stock_dir, stock_diffuse = model.light_dir.copy(), model.light_diffuse.copy()
    done = relight(model, 3, rng(axis="light"))
    for index in range(model.nlight):
        cosine = np.dot(model.light_dir[index], stock_dir[index]) / np.linalg.norm(stock_dir[index])
        assert np.rad2deg(np.arccos(cosine)) == pytest.approx(LIGHT_TURN_DEG * 3)
        assert not np.allclose(model.light_diffuse[index], stock_diffuse[index])
    np.testing.assert_array_equal(model.cam_pos, mujoco.MjModel.from_xml_string(SCENE).cam_pos)
    again = mujoco.MjModel.from_xml_string(SCENE)
    assert relight(again, 3, rng(axis="light")) == done
    np.testing.assert_array_equal(again.light_diffuse, model.light_diffuse)


def test_background_surfaces_are_blended_towards_asset_textures_level_by_level(model, tmp_path):
    candidate = tmp_path / "red_plaster.png"
    Image.fromarray(np.full((16, 16, 3), (200, 20, 20), np.uint8)).save(candidate)
    materials = background_materials(model, owners=["cup_1"])
    assert materials == ["floor"]  # the object's material is not background
    texture = model.mat_texid[0, mujoco.mjtTextureRole.mjTEXROLE_RGB]
    start, size = model.tex_adr[texture], model.tex_width[texture] * model.tex_height[texture] * 3
    stock = model.tex_data[start : start + size].astype(float).reshape(-1, 3)
    uploaded, changes = [], {}
    for level in (1, 5):
        blended = mujoco.MjModel.from_xml_string(SCENE)
        done = retexture(blended, materials, [candidate], level, rng(axis="background"), uploaded.append)
        assert done["textures"] == {"floor": "red_plaster.png"}
        pixels = blended.tex_data[start : start + size].astype(float).reshape(-1, 3)
        changes[level] = np.abs(pixels - stock).mean()
        other = blended.mat_texid[1, mujoco.mjtTextureRole.mjTEXROLE_RGB]  # the cup's texture is untouched
        np.testing.assert_array_equal(
            blended.tex_data[blended.tex_adr[other] :], model.tex_data[model.tex_adr[other] :]
        )
    np.testing.assert_allclose(pixels, np.tile([200, 20, 20], (len(pixels), 1)), atol=1)  # level 5: swapped
    assert changes[5] == pytest.approx(5 * changes[1], rel=0.05)
    assert uploaded == [texture, texture]


def test_joint_offsets_and_object_shifts_stay_within_the_levels_bound_and_touch_nothing_else():
    state = np.arange(20, dtype=float)
    joints = [0, 1, 2, 3]
    offset = offset_joints(state, joints, 4, rng(axis="robot"))
    change = offset - state
    assert np.all(np.abs(change[1:5]) <= JOINT_OFFSET_RAD * 4) and np.abs(change[1:5]).max() > JOINT_OFFSET_RAD
    assert np.all(change[5:] == 0) and change[0] == 0  # time and every other coordinate unchanged
    np.testing.assert_array_equal(offset, offset_joints(state, joints, 4, rng(axis="robot")))
    np.testing.assert_allclose(offset_joints(state, joints, 1, rng(axis="robot")) - state, change / 4)

    shifted = shift_objects(state, [10], 5, rng(axis="layout"))
    change = shifted - state
    assert np.all(np.abs(change[11:13]) <= OBJECT_SHIFT_M * 5) and np.abs(change[11:13]).max() > 0
    assert np.flatnonzero(change).tolist() == [11, 12]  # x and y of the object (after time); height, orientation stay


def test_sensor_noise_and_blur_grow_with_the_level_and_are_reproducible():
    image = np.asarray(Image.radial_gradient("L").resize((32, 32)).convert("RGB"))
    assert corrupt_image(image, 0, rng(axis="noise")) is image
    spread = [
        np.abs(corrupt_image(image, level, rng(axis="noise")).astype(float) - image).mean() for level in (1, 3, 5)
    ]
    assert spread == sorted(spread) and spread[0] > 0
    np.testing.assert_array_equal(
        corrupt_image(image, 3, rng(axis="noise")), corrupt_image(image, 3, rng(axis="noise"))
    )
    # A one-pixel checkerboard: the noise is uncorrelated with it, the blur flattens it.
    sign = np.where(np.add.outer(np.arange(32), np.arange(32)) % 2 == 0, 1.0, -1.0)[..., None]
    checkerboard = np.repeat(np.where(sign > 0, 200, 56), 3, axis=2).astype(np.uint8)
    contrast = [
        ((corrupt_image(checkerboard, level, rng(axis="noise")).astype(float) - 128) * sign).mean() for level in (1, 5)
    ]
    assert abs(contrast[1]) < 0.1 * contrast[0]
