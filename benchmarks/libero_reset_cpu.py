"""LIBERO env resets: LeRobot's `LiberoEnv` against `envs.libero.libero_task_env_class()`, in one run.

Usage from the repository root (LIBERO's assets as `cotinyvla demos` needs them):
    .venv/bin/python benchmarks/libero_reset_cpu.py > benchmarks/results/libero_reset_cpu.md

For each renderer (LIBERO's, and `render_fast` on LeRobot's reset as this package rendered it before), the stock
env and this package's env run the same task, episodes and seeds one env at a time, in alternating rounds. Each
round builds the env, resets it `--episodes` times and takes `--steps` random actions after each reset; the
table gives seconds for the first reset (the env's build included), for each later reset, and the ratios. Every
observation of both envs (each reset's and each step's, frames and state) must be equal, or the script stops.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import platform
import time

import numpy as np
import torch

from lerobot_cotinyvla.envs.libero import libero_task_env_class, prepare_libero, render_fast, task_env_settings


def stock_env_class(fast_render: bool) -> type:
    """LeRobot's `LiberoEnv`; with ``fast_render``, `render_fast` applied after its reset as this package did."""
    from lerobot.sim.integrations.libero import LiberoEnv

    class StockEnv(LiberoEnv):
        def reset(self, seed=None, **kwargs):
            observation, info = super().reset(seed=seed, **kwargs)
            if fast_render:
                render_fast(self._env.env)
                observation = self._format_raw_obs(self._env.env._get_observations(force_update=True))
            return observation, info

    return StockEnv


def flat(observation: dict, prefix: str = "") -> dict[str, np.ndarray]:
    out = {}
    for key, value in observation.items():
        if isinstance(value, dict):
            out |= flat(value, f"{prefix}{key}/")
        elif value is not None:
            out[prefix + key] = np.asarray(value)
    return out


def run(env_class: type, kwargs: dict, episodes: int, steps: int, actions: np.ndarray) -> tuple[list, list]:
    """Seconds per reset and every observation, for one env built here."""
    env = env_class(**kwargs)
    seconds, observations = [], []
    try:
        for episode in range(episodes):
            started = time.perf_counter()
            observation, _ = env.reset(seed=7 + episode)
            seconds.append(time.perf_counter() - started)
            observations.append(flat(observation))
            for step in range(steps):
                observation, *_ = env.step(actions[episode, step])
                observations.append(flat(observation))
    finally:
        env.close()
    return seconds, observations


def measure(args: argparse.Namespace) -> list[tuple[bool, int, list, list]]:
    """Per renderer and round: the stock env's and this package's seconds per reset, their observations checked."""
    prepare_libero()
    settings = task_env_settings(args.suite, args.task_id, args.image_size)
    actions = np.random.default_rng(0).uniform(-1, 1, (args.episodes, args.steps, 7)).astype(np.float32)
    actions[..., 6] = np.sign(actions[..., 6])
    rows = []
    for fast in (False, True):
        for round_ in range(args.rounds):  # one env at a time: robosuite renders into the GL context made current last
            stock_seconds, stock = run(stock_env_class(fast), settings, args.episodes, args.steps, actions)
            ours = libero_task_env_class()
            our_seconds, mine = run(ours, {**settings, "fast_render": fast}, args.episodes, args.steps, actions)
            assert len(stock) == len(mine)
            for index, (want, got) in enumerate(zip(stock, mine, strict=True)):
                assert want.keys() == got.keys(), index
                for key in want:
                    np.testing.assert_array_equal(got[key], want[key], err_msg=f"observation {index}: {key}")
            rows.append((fast, round_ + 1, stock_seconds, our_seconds))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--suite", default="libero_goal")
    parser.add_argument("--task-id", type=int, default=1)
    parser.add_argument("--image-size", type=int, default=64)
    parser.add_argument("--episodes", type=int, default=3, help="resets per env")
    parser.add_argument("--steps", type=int, default=5, help="random actions after each reset")
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    with contextlib.redirect_stdout(io.StringIO()):  # LIBERO prints its task order and asset notes
        rows = measure(args)
    renderer = {False: "LIBERO's", True: "render_fast"}
    print(
        f"LIBERO {args.suite} task {args.task_id}, {args.image_size}x{args.image_size} cameras, "
        f"{args.episodes} resets per env with {args.steps} random actions after each; "
        f"{platform.processor() or platform.machine()}, torch {torch.__version__}\n"
    )
    print(
        "| renderer | round | first reset, stock (s) | first reset, ours (s) | ratio | later resets, stock (s) "
        "| later resets, ours (s) | ratio |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for fast, round_, stock_seconds, our_seconds in rows:
        later_stock, later_ours = np.mean(stock_seconds[1:]), np.mean(our_seconds[1:])
        print(
            f"| {renderer[fast]} | {round_} | {stock_seconds[0]:.2f} | {our_seconds[0]:.2f} | "
            f"{stock_seconds[0] / our_seconds[0]:.2f}x | {later_stock:.2f} | {later_ours:.2f} | "
            f"{later_stock / later_ours:.2f}x |"
        )
    print(
        f"\nEvery observation equal, frames and state, bit for bit: {args.episodes * (args.steps + 1)} per env "
        f"and row, {len(rows) * args.episodes * (args.steps + 1)} of each env in all."
    )


if __name__ == "__main__":
    main()
