"""Simulator environments: LIBERO set-up and the observations it hands a policy."""
