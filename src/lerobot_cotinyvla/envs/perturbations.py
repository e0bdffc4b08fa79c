"""The offline robustness suite's seven axes: what each does to a stock LIBERO scene at difficulty levels 0-5.

LIBERO-Plus builds its perturbed tasks from alternative BDDL and scene files and its own asset archive. This suite
perturbs the stock scene in place, with nothing but `hf-libero` and LIBERO's asset pack, so that it runs offline;
its axes follow LIBERO-Plus's, its numbers are not LIBERO-Plus numbers.

One episode draws one perturbation from its seed and the axis; the level scales it, so that level 5 is level 1's
change five times over (the same camera direction, the same replacement textures, the same added words) and level
0 is the stock task. Per level L:

- camera: the third-person camera moved by CAMERA_SHIFT_M x L and turned by CAMERA_TURN_DEG x L about a random axis;
- robot: each arm joint's initial angle offset by up to JOINT_OFFSET_RAD x L (uniform, one draw per joint);
- language: a rewrite held out from the 800 training paraphrases (`held_out_language.py`): level 1 changes the verb
  to one the paraphrases never use, each further level adds a clause, filler words or a preamble sentence;
- light: every light turned by LIGHT_TURN_DEG x L, its brightness scaled by 1 +- LIGHT_GAIN x L and its colour
  tinted by up to LIGHT_TINT x L per channel;
- background: every background surface (floor, walls, table: the scene's textured materials that belong to no
  object or robot) blended towards another texture of the asset pack, L / 5 of the way;
- noise: Gaussian blur of BLUR_SIGMA_PX x L and Gaussian noise of NOISE_SIGMA x L (of 255) on the third-person image
  only (as LIBERO-Plus does), drawn anew at every step;
- layout: every free object shifted by up to OBJECT_SHIFT_M x L in x and y before the scene settles.

Not done: LIBERO-Plus's layout axis also adds distractor objects, which needs a new scene (and init states that
fit it); its camera axis has its own viewpoints. Both are out of reach of an in-place change.
"""

from __future__ import annotations

import re
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lerobot_cotinyvla.envs.libero_plus import AXES, LEVELS
from lerobot_cotinyvla.errors import InputError

THIRD_PERSON_CAMERA = "agentview"
STOCK = "stock"  # level 0: the unperturbed task, shared by every axis (the control arm)

CAMERA_SHIFT_M, CAMERA_TURN_DEG = 0.015, 2.0
JOINT_OFFSET_RAD = 0.03
LIGHT_TURN_DEG, LIGHT_GAIN, LIGHT_TINT = 8.0, 0.12, 0.05
BLUR_SIGMA_PX, NOISE_SIGMA = 0.3, 3.0
OBJECT_SHIFT_M = 0.01


@dataclass(frozen=True)
class Cell:
    """One axis at one level; the control arm is (STOCK, 0)."""

    axis: str
    level: int

    def task_group(self, suite: str) -> str:
        """The name lerobot-eval files the cell's tasks under (its `task_group`), e.g. ``libero_spatial@camera-3``."""
        return f"{suite}@{self.axis}-{self.level}"


CONTROL = Cell(STOCK, 0)
_GROUP = re.compile(r"^(?P<suite>[a-z0-9_]+)@(?P<axis>[a-z]+)-(?P<level>\d)$")


def parse_task_group(name: str) -> tuple[str, Cell] | None:
    """(suite, cell) of a robustness task group; None for any other group name."""
    match = _GROUP.match(name)
    if match is None:
        return None
    cell = Cell(match["axis"], int(match["level"]))
    if cell != CONTROL and (cell.axis not in AXES or cell.level not in LEVELS):
        raise InputError(f"task group {name!r}: expected an axis of {AXES} at level 1-5, or {STOCK}-0")
    return match["suite"], cell


def parse_cells(axis: str, level: str) -> list[Cell]:
    """The cells of ``--env.axis`` and ``--env.level``: comma lists or ``all``; level 0 adds the control arm once."""
    axes = list(AXES) if axis.strip() == "all" else [a.strip() for a in axis.split(",") if a.strip()]
    unknown = [a for a in axes if a not in AXES]
    if unknown or not axes:
        raise InputError(f"axis: expected 'all' or a comma list of {', '.join(AXES)}; got {axis!r}")
    try:
        levels = [0, *LEVELS] if level.strip() == "all" else sorted({int(v) for v in level.split(",") if v.strip()})
    except ValueError:
        levels = [-1]
    if not levels or any(v not in (0, *LEVELS) for v in levels):
        raise InputError(f"level: expected 'all' or a comma list of levels 0-5 (0: the stock task); got {level!r}")
    cells = [CONTROL] if 0 in levels else []
    return cells + [Cell(a, v) for a in axes for v in levels if v > 0]


def episode_generator(seed: int | None, axis: str) -> np.random.Generator:
    """The draws of one episode's perturbation: from the episode's seed and the axis, not the level (see above)."""
    return np.random.default_rng(np.random.SeedSequence([seed or 0, zlib.crc32(axis.encode())]))


# Initial state: the flattened MuJoCo state LIBERO's init states hold, (time, qpos, qvel).


def offset_joints(state: np.ndarray, qpos_indexes: list[int], level: int, rng: np.random.Generator) -> np.ndarray:
    """``state`` with the arm's initial joint angles offset (robot axis)."""
    offsets = rng.uniform(-1.0, 1.0, len(qpos_indexes)) * JOINT_OFFSET_RAD * level
    state = state.copy()
    state[1 + np.asarray(qpos_indexes)] += offsets
    return state


def shift_objects(state: np.ndarray, free_joint_qpos: list[int], level: int, rng: np.random.Generator) -> np.ndarray:
    """``state`` with every free object moved in the table plane (layout axis); ``free_joint_qpos`` are the first
    qpos addresses (x) of the objects' free joints."""
    shifts = rng.uniform(-1.0, 1.0, (len(free_joint_qpos), 2)) * OBJECT_SHIFT_M * level
    state = state.copy()
    for address, shift in zip(free_joint_qpos, shifts, strict=True):
        state[1 + address : 3 + address] += shift
    return state


# The scene's model: camera, lights, textures. Rendering reads them; the physics does not.


def move_camera(model, camera: str, level: int, rng: np.random.Generator) -> dict:
    """Move and turn a camera of a MuJoCo model in place; returns what was done."""
    import mujoco

    index = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    direction, axis = _unit(rng.normal(size=3)), _unit(rng.normal(size=3))
    shift, angle = direction * CAMERA_SHIFT_M * level, np.deg2rad(CAMERA_TURN_DEG * level)
    turn = np.empty(4)
    mujoco.mju_axisAngle2Quat(turn, axis, angle)
    quat = np.empty(4)
    mujoco.mju_mulQuat(quat, turn, model.cam_quat[index].copy())
    model.cam_pos[index] += shift
    model.cam_quat[index] = quat
    return {"camera": camera, "shift_m": shift.round(4).tolist(), "turn_deg": round(float(np.rad2deg(angle)), 2)}


def relight(model, level: int, rng: np.random.Generator) -> dict:
    """Turn, dim or brighten, and tint every light of a MuJoCo model in place; returns what was done."""
    done = []
    for index in range(model.nlight):
        direction = np.asarray(model.light_dir[index], dtype=float)
        axis = _unit(np.cross(direction, rng.normal(size=3)))
        angle = np.deg2rad(LIGHT_TURN_DEG * level)
        turned = direction * np.cos(angle) + np.cross(axis, direction) * np.sin(angle)  # axis is normal to direction
        gain = 1.0 + (1 if rng.random() < 0.5 else -1) * LIGHT_GAIN * level
        tint = 1.0 + rng.uniform(-1.0, 1.0, 3) * LIGHT_TINT * level
        model.light_dir[index] = turned
        model.light_diffuse[index] = np.clip(model.light_diffuse[index] * gain * tint, 0.0, 1.0)
        done.append({"turn_deg": LIGHT_TURN_DEG * level, "gain": round(gain, 3), "tint": tint.round(3).tolist()})
    return {"lights": done}


def background_materials(model, owners: list[str]) -> list[str]:
    """The scene's textured materials that belong to no object or robot (named after ``owners``), in model order."""
    import mujoco

    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_MATERIAL, i) or "" for i in range(model.nmat)]
    return [
        name
        for index, name in enumerate(names)
        if model.mat_texid[index, mujoco.mjtTextureRole.mjTEXROLE_RGB] >= 0
        and not any(name.startswith(owner) for owner in owners)
    ]


def retexture(
    model, materials: list[str], candidates: list[Path], level: int, rng: np.random.Generator, upload
) -> dict:
    """Blend each material's texture towards a texture file drawn from ``candidates`` (level / 5 of the way), in the
    model's texture data; ``upload(texture_id)`` sends a changed texture to the renderer."""
    import mujoco
    from PIL import Image

    done = {}
    for material in materials:
        replacement = candidates[int(rng.integers(len(candidates)))]
        texture = model.mat_texid[
            mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_MATERIAL, material), mujoco.mjtTextureRole.mjTEXROLE_RGB
        ]
        width, height, channels = (int(a[texture]) for a in (model.tex_width, model.tex_height, model.tex_nchannel))
        cube = model.tex_type[texture] == mujoco.mjtTexture.mjTEXTURE_CUBE
        face_height = width if cube else height
        image = Image.open(replacement).convert("RGBA" if channels == 4 else "RGB").resize((width, face_height))
        pixels = np.tile(np.asarray(image), (height // face_height, 1, 1)).reshape(-1)
        start = model.tex_adr[texture]
        stock = model.tex_data[start : start + pixels.size].astype(np.float32)
        blend = level / len(LEVELS)
        model.tex_data[start : start + pixels.size] = np.round((1 - blend) * stock + blend * pixels).astype(np.uint8)
        upload(texture)
        done[material] = replacement.name
    return {"textures": done, "blend": level / len(LEVELS)}


# The third-person image.


def corrupt_image(image: np.ndarray, level: int, rng: np.random.Generator) -> np.ndarray:
    """A blurred, noisy copy of an (H, W, 3) uint8 image."""
    if level == 0:
        return image
    blurred = _gaussian_blur(image.astype(np.float32), BLUR_SIGMA_PX * level)
    noisy = blurred + rng.normal(0.0, NOISE_SIGMA * level, image.shape)
    return np.clip(np.round(noisy), 0, 255).astype(np.uint8)


def _gaussian_blur(image: np.ndarray, sigma: float) -> np.ndarray:
    """Separable Gaussian blur over height and width, edges repeated."""
    radius = max(1, int(np.ceil(3 * sigma)))
    taps = np.exp(-0.5 * (np.arange(-radius, radius + 1) / sigma) ** 2)
    taps /= taps.sum()
    for axis in (0, 1):
        padded = np.pad(image, [(radius, radius) if a == axis else (0, 0) for a in range(image.ndim)], mode="edge")
        size = image.shape[axis]
        image = sum(tap * np.take(padded, range(k, k + size), axis=axis) for k, tap in enumerate(taps))
    return image


def _unit(vector: np.ndarray) -> np.ndarray:
    return vector / np.linalg.norm(vector)
