"""Simulator environments: every `--env.type` this package registers, LIBERO-Plus shards and the LIBERO set-up."""
