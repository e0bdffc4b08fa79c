"""What the tests build on, shared by several test modules and imported as `tests.support.<module>`; none of it
is a test. The scripts here (`fake_hub.py`, `rank_probe.py`) also run as programs, so no module here may be
named like an installed top-level package: a script's folder comes first on its `sys.path`."""
