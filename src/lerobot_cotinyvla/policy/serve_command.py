"""`cotinyvla serve`: its arguments and what it runs (`robot_run.serve`, LeRobot's policy server)."""

from __future__ import annotations

import argparse

# PolicyServerConfig's fields, each a flag of the verb.
SERVER_FIELDS = ("host", "port", "fps", "inference_latency", "obs_queue_timeout")


def add_serve_command(subcommands) -> None:
    parser = subcommands.add_parser(
        "serve", help="LeRobot's async-inference policy server with CoTinyVLA allowed (for its robot client)"
    )
    parser.add_argument("--host", default="127.0.0.1", help="address to listen on")
    parser.add_argument("--port", type=int, default=8080)
    parser.add_argument("--fps", type=int, default=30, help="the robot's control rate: action i of a chunk is i/fps on")
    parser.add_argument(
        "--inference-latency", type=float, default=0.0, help="least seconds per chunk request (the server sleeps)"
    )
    parser.add_argument(
        "--obs-queue-timeout", type=float, default=2.0, help="seconds a chunk request waits for an observation"
    )
    parser.set_defaults(run=run_serve)


def run_serve(args: argparse.Namespace) -> None:
    from lerobot.async_inference.configs import PolicyServerConfig

    from lerobot_cotinyvla.policy.robot_run import serve

    serve(PolicyServerConfig(**{name: getattr(args, name) for name in SERVER_FIELDS}))
