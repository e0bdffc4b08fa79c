"""Evaluation: closed-loop runs in LeRobot's own rollout loop, their statistics, and `cotinyvla report`."""
