"""Kernels and cache extensions the engine runs on: multi-token cache continuation and CPU fast paths."""
