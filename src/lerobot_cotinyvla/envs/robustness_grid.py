"""`cotinyvla robustness-grid`: one third-person frame per axis and level of the offline suite, as one picture.

Each frame is the first observation of episode 0 of one task (init state 0, the protocol's evaluation seed) in its
cell, exactly what a policy sees at the start of that episode in `--env.type=cotinyvla_libero_robust`; the language
row shows the instruction the policy is given instead, since its image is the stock one.
"""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np

from lerobot_cotinyvla.atomic_files import replace_atomically
from lerobot_cotinyvla.envs.perturbations import AXES, CONTROL, Cell
from lerobot_cotinyvla.errors import InputError, OutputExistsError


def cell_frames(
    suite: str, task_id: int, axes: tuple[str, ...], levels: tuple[int, ...], size: int
) -> dict[Cell, tuple[np.ndarray, str]]:
    """The upright third-person frame and the instruction of episode 0 in the control cell and every (axis, level),
    from LeRobot's `make_env` as lerobot-eval builds and seeds it."""
    from lerobot.envs import make_env

    from lerobot_cotinyvla.envs.libero import PROTOCOL_SEED, THIRD_PERSON_KEY, prepare_libero
    from lerobot_cotinyvla.envs.perturbations import parse_task_group
    from lerobot_cotinyvla.envs.robustness_suite import CoTinyVLARobustLiberoEnv

    prepare_libero()
    config = CoTinyVLARobustLiberoEnv(
        task=suite,
        task_ids=[task_id],
        observation_height=size,
        observation_width=size,
        axis=",".join(axes),
        level=",".join(str(v) for v in (0, *levels)),
    )
    frames = {}
    for group, tasks in make_env(config, n_envs=1, use_async_envs=False).items():
        env = tasks[task_id]
        try:
            observation, _ = env.reset(seed=[PROTOCOL_SEED])
            _, cell = parse_task_group(group)
            frames[cell] = (observation[THIRD_PERSON_KEY][0], env.call("task_description")[0])
        finally:
            env.close()
    return frames


def grid_png(frames: dict[Cell, tuple[np.ndarray, str]], axes: tuple[str, ...], levels: tuple[int, ...]) -> bytes:
    """PNG: a row per axis, the stock frame then one column per level."""
    import io

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    columns = 1 + len(levels)  # the stock frame, then one per level
    figure = Figure(figsize=(1.9 * columns, 1.9 * len(axes)), layout="constrained")
    FigureCanvasAgg(figure)
    panels = figure.subplots(len(axes), columns, squeeze=False)
    for row, axis in enumerate(axes):
        for column, level in enumerate((0, *levels)):
            cell = CONTROL if level == 0 else Cell(axis, level)
            image, instruction = frames[cell]
            panel = panels[row][column]
            panel.imshow(image)
            panel.set_xticks([])
            panel.set_yticks([])
            if axis == "language":
                wrapped = textwrap.fill(instruction, 30)
                panel.text(
                    0.5,
                    0.5,
                    wrapped,
                    transform=panel.transAxes,
                    ha="center",
                    va="center",
                    fontsize=4.5,
                    bbox={"facecolor": "white", "alpha": 0.85, "linewidth": 0},
                )
            if row == 0:
                panel.set_title("stock (level 0)" if level == 0 else f"level {level}", fontsize=8)
            if column == 0:
                panel.set_ylabel(axis, fontsize=8)
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=110)
    return buffer.getvalue()


def write_robustness_grid(
    out: str | Path,
    suite: str = "libero_spatial",
    task_id: int = 0,
    axes: str = "all",
    levels: str = "1,3,5",
    size: int = 128,
) -> Path:
    """Render the grid into ``out`` (a new .png file: an existing one is never replaced); ``axes`` and ``levels``
    are comma lists (rows; columns after the stock frame), as `cotinyvla robustness-grid` takes them."""
    out = Path(out)
    if out.suffix != ".png":
        raise InputError(f"--out: expected a .png file name, got {out}")
    if out.exists():
        raise OutputExistsError(f"{out} exists; choose another --out")
    axes = AXES if axes == "all" else tuple(a.strip() for a in axes.split(",") if a.strip())
    if not axes or any(a not in AXES for a in axes):
        raise InputError(f"--axes: expected 'all' or a comma list of {', '.join(AXES)}; got {','.join(axes)!r}")
    try:
        levels = tuple(int(v) for v in levels.split(",") if v.strip())
    except ValueError:
        levels = ()
    if not levels or any(level not in range(1, 6) for level in levels):
        raise InputError(f"--levels: expected a comma list of levels 1-5; got {levels or 'none'}")
    frames = cell_frames(suite, task_id, axes, levels, size)
    out.parent.mkdir(parents=True, exist_ok=True)
    replace_atomically(out, grid_png(frames, axes, levels))
    return out
