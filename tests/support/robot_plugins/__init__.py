"""Robot plugins as LeRobot finds installed ones: each folder here is a top-level `lerobot_robot_*` package in a
robot process (this folder on its PYTHONPATH, `robot_runtime.plugin_environment`), and the tests import it as
`tests.support.robot_plugins.<name>`; hence the relative imports inside."""
