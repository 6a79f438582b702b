"""Every command module listed in slam.cli is present and registered (no silently missing command)."""

import importlib

from slam import cli


def test_every_listed_command_module_exists_and_registers():
    for mod in cli.COMMAND_MODULES:
        assert hasattr(importlib.import_module(mod), "register"), mod
    names = {c.name for c in cli.app.registered_commands}
    assert {"eval-traj", "datasets", "render", "odometry", "vpr", "train", "map", "run"} <= names
