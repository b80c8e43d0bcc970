"""Without the ROS 2 extra, the ROS commands say what to install (these run with or without the extra)."""

from __future__ import annotations

import builtins
import importlib
import sys
from typing import Any

import pytest

from ros import INSTALL_HINT, RosUnavailable, missing_ros, require_ros


@pytest.fixture()
def no_rclpy(monkeypatch: pytest.MonkeyPatch) -> None:
    """Make `import rclpy` fail as it does where the extra is not installed."""
    real_import = importlib.import_module
    real_builtin = builtins.__import__

    def fake_import_module(name: str, package: str | None = None) -> Any:
        if name == "rclpy" or name.startswith("rclpy."):
            raise ModuleNotFoundError("No module named 'rclpy'")
        return real_import(name, package)

    def fake_builtin(name: str, *args: Any, **kwargs: Any) -> Any:
        if name == "rclpy" or name.startswith("rclpy."):
            raise ModuleNotFoundError("No module named 'rclpy'")
        return real_builtin(name, *args, **kwargs)

    monkeypatch.setattr(importlib, "import_module", fake_import_module)
    monkeypatch.setattr(builtins, "__import__", fake_builtin)
    for name in [n for n in sys.modules if n == "rclpy" or n.startswith("rclpy.")]:
        monkeypatch.delitem(sys.modules, name)


def test_missing_rclpy_names_the_install_command(no_rclpy: None) -> None:
    message = missing_ros()
    assert message is not None
    assert "pip install -e '.[ros]'" in message
    assert "rclpy" in message
    with pytest.raises(RosUnavailable, match=r"pip install -e '\.\[ros\]'"):
        require_ros()
    assert "build_ros_interfaces.sh" in INSTALL_HINT


@pytest.mark.parametrize("command", [["ros-sim"], ["ros-detect", "--query", "red cube"], ["ros-pick", "red cube"]])
def test_ros_commands_without_the_extra_exit_2_with_the_hint(
    no_rclpy: None, command: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    from ros import cli as ros_cli

    assert ros_cli.main(command) == 2
    err = capsys.readouterr().err
    assert "pip install -e '.[ros]'" in err


def test_camera_ros_without_the_extra_says_what_to_install(no_rclpy: None) -> None:
    import argparse

    from ros import cli as ros_cli

    parser = argparse.ArgumentParser()
    ros_cli.add_camera_option(parser)
    parser.add_argument("--objects", type=int, default=6)
    parser.add_argument("--graspable-only", action="store_true")
    assert ros_cli.camera_cell_factory(parser.parse_args([])) is None  # --camera sim: the default cell
    with pytest.raises(RosUnavailable, match=r"pip install -e '\.\[ros\]'"):  # a RuntimeError: cli reports it
        ros_cli.camera_cell_factory(parser.parse_args(["--camera", "ros"]))


def test_cli_help_and_bad_arguments(capsys: pytest.CaptureFixture[str]) -> None:
    from core.grasp import PICK_PHASES
    from ros import cli as ros_cli

    assert set(ros_cli.SUBCOMMANDS) == set(ros_cli.COMMANDS)
    for command in ros_cli.COMMANDS:
        assert ros_cli.SUBCOMMANDS[command](["--help"]) == 0
        assert "usage: pick-console " + command in capsys.readouterr().out
    assert ros_cli.main([]) == 2
    assert ros_cli.main(["ros-sim", "--rate", "0"]) == 2
    assert ros_cli.main(["ros-sim", "--objects", "11"]) == 2
    assert ros_cli.main(["export", "x.rrd"]) == 2  # --bag is required
    assert ros_cli.PICK_PHASES == PICK_PHASES
    capsys.readouterr()
