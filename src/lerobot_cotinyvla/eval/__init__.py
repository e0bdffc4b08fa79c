"""Evaluation in LeRobot's own rollout loop, with the PLAN/THINK each episode produced."""
