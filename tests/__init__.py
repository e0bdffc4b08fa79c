"""CoTinyVLA's tests: a package, so its helpers import as `tests.support.*` from the repository root (pytest's
rootdir-based import) and no test module imports another. tests/README.md maps each source module to its tests."""
