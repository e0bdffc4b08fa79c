"""Around a rollout: the per-episode records and THINK videos an env writes, and the folder lerobot-eval leaves."""
