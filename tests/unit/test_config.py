"""The robot configuration: embedded defaults, layering, and errors that name source, field and value."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import pytest

from runtime.config import (
    ConfigError,
    RobotConfig,
    add_config_arguments,
    config_from_args,
    config_to_dict,
    default_config,
    load_config,
    parse_override,
    read_defaults,
)


def _error(overrides: list[str] | None = None, path: Path | None = None) -> str:
    with pytest.raises(ConfigError) as info:
        load_config(path, overrides or [])
    return str(info.value)


def test_defaults_load_with_the_default_scene() -> None:
    cfg = default_config()
    assert isinstance(cfg, RobotConfig)
    assert cfg.robot.id == "rhex1"
    assert (cfg.landmark.rho1_m, cfg.landmark.rho2_m, cfg.landmark.alpha_rad) == (0.5, 0.5, math.pi / 2)
    assert (cfg.camera.width_px, cfg.camera.height_px, cfg.camera.fx_px, cfg.camera.fy_px) == (640, 480, 520, 520)
    assert cfg.camera.mount_height_m == 0.25
    assert cfg.supervisor.goal == (0.0, -1.6, 0.0)
    assert (cfg.driver.can_interface, cfg.driver.can_channel, cfg.driver.can_port) == (
        "udp_multicast", "239.74.163.2", 43113)
    assert cfg.zenoh.multicast_scouting is False and cfg.zenoh.mode == "client"
    assert cfg.router.listen == ("tcp/127.0.0.1:7447",) and cfg.zenoh.connect == cfg.router.listen
    assert cfg.gait.speeds_mps[0] == 0.0 and cfg.driver.deadman_timeout_s > 0
    assert math.isclose(cfg.camera.half_fov_rad, math.atan(320.5 / 520))


def test_every_default_section_exists_and_is_complete() -> None:
    table = read_defaults()
    assert set(table) == set(RobotConfig.__struct_fields__)
    assert config_to_dict(default_config()).keys() == table.keys()


def test_a_file_overrides_only_what_it_names(tmp_path: Path) -> None:
    path = tmp_path / "robot.toml"
    path.write_text('[robot]\nid = "rhex7"\n\n[driver]\ncan_interface = "socketcan"\ncan_channel = "can0"\n')
    cfg = load_config(path)
    assert cfg.robot.id == "rhex7"
    assert (cfg.driver.can_interface, cfg.driver.can_channel) == ("socketcan", "can0")
    assert cfg.driver.deadman_timeout_s == default_config().driver.deadman_timeout_s


def test_set_overrides_win_over_the_file(tmp_path: Path) -> None:
    path = tmp_path / "robot.toml"
    path.write_text("[supervisor]\nbeta = 1.5\n")
    cfg = load_config(path, ["supervisor.beta=0.5", "robot.id=bare_string", 'zenoh.connect=["tcp/10.0.0.2:7447"]',
                             "supervisor.goal=[0.1, -1.0, 0.2]", "zenoh.extra.transport/link/tx/lease=2000"])
    assert cfg.supervisor.beta == 0.5
    assert cfg.robot.id == "bare_string"
    assert cfg.zenoh.connect == ("tcp/10.0.0.2:7447",)
    assert cfg.supervisor.goal == (0.1, -1.0, 0.2)
    assert cfg.zenoh.extra == {"transport/link/tx/lease": 2000}
    assert load_config(path, ["supervisor.beta=3", "supervisor.beta=4"]).supervisor.beta == 4  # last wins


def test_the_error_names_file_field_and_value(tmp_path: Path) -> None:
    path = tmp_path / "robot.toml"
    path.write_text("[supervisor]\nbeta = -1\n")
    assert _error(path=path) == f"{path}: supervisor.beta: expected float > 0.0, got -1"
    assert _error(["supervisor.beta=-1"]) == "--set supervisor.beta=-1: supervisor.beta: expected float > 0.0, got -1"


@pytest.mark.parametrize(
    ("override", "field", "says"),
    [
        ("supervisor.beta=abc", "supervisor.beta", 'expected float, got "abc"'),
        ("supervisor.phi_target=1.5", "supervisor.phi_target", "expected float < 1.0, got 1.5"),
        ("supervisor.phi_target=nan", "supervisor.phi_target", "got nan"),
        ("supervisor.goal=[0, 1]", "supervisor.goal", "expected array of length 3, got [0, 1]"),
        ("supervisor.goal=[0, 1, inf]", "supervisor.goal[2]", "expected a finite number, got inf"),
        ("supervisor.sigma=sigma9", "supervisor.sigma", 'expected one of "sigma1", "sigma2", "sigma3", got "sigma9"'),
        ("supervisor.bta=1", "supervisor.bta", "unknown field (did you mean 'beta'?)"),
        ("supervisor.delta=0.0005", "supervisor.gamma", "expected gamma < delta = 0.0005"),
        ("zenoh.mode=router", "zenoh.mode", 'expected one of "client", "peer", got "router"'),
        ('zenoh.connect=["foo"]', "zenoh.connect[0]", 'got "foo"'),
        ("zenoh.connect=[]", "zenoh.connect", "a client needs at least one endpoint"),
        ("zenoh.retry_max_s=0.01", "zenoh.retry_max_s", "expected >= retry_initial_s"),
        ("robot.id=a/b", "robot.id", 'got "a/b"'),
        ("robot.id=3", "robot.id", "expected str, got 3"),
        ("camera.cx_px=900", "camera.cx_px", "expected 0 <= cx_px <= width_px = 640, got 900.0"),
        ("camera.width_px=640.5", "camera.width_px", "expected int, got 640.5"),
        ("camera.distortion=[0, 0, 0, 0, nan]", "camera.distortion[4]", "expected a finite number, got nan"),
        ("landmark.alpha_rad=4", "landmark.alpha_rad", "expected float < 3.14159"),
        ("landmark.beacon_colors_bgr=[[0,0,256],[0,0,0],[0,0,0]]", "landmark.beacon_colors_bgr[0][2]",
         "expected int <= 255, got 256"),
        ("gait.speeds_mps=[0.1, 0.2]", "gait.speeds_mps", "expected level 0 (the first entry) to be 0.0"),
        ("gait.speeds_mps=[0.0, 0.2, 0.1]", "gait.speeds_mps", "expected strictly increasing speeds"),
        ("driver.can_port=70000", "driver.can_port", "expected int <= 65535, got 70000"),
        ("driver.deadman_timeout_s=0.05", "driver.deadman_timeout_s", "expected > 2 command periods"),
        ("driver.refresh_rate_hz=100", "driver.refresh_rate_hz", "expected <= max_command_rate_hz"),
        ("sim_robot.watchdog_timeout_s=0.05", "sim_robot.watchdog_timeout_s", "expected > 2 refresh periods"),
        ("capture.source=replay", "capture.replay_path", "source 'replay' needs a video file"),
        ("runtime.log_level=loud", "runtime.log_level", "expected one of"),
        ("telemetry.memory_limit_mb=1", "telemetry.memory_limit_mb", "expected int >= 16, got 1"),
        ("nosuch.x=1", "nosuch", "unknown field (known: robot, zenoh"),
        ("supervisor=3", "supervisor", "expected a table (section), got 3"),
        ("supervisor.beta.x=3", "supervisor.beta", "expected a value, not a table"),
    ],
)
def test_each_bad_field_is_named(override: str, field: str, says: str) -> None:
    message = _error([override])
    assert message.startswith(f"--set {override}: {field}: "), message
    assert says in message, message


def test_errors_name_the_layer_the_value_came_from(tmp_path: Path) -> None:
    path = tmp_path / "robot.toml"
    path.write_text("[supervisor]\ngamma = 0.5\n")
    # gamma comes from the file, delta from the command line: the rule names gamma, the blame goes to the
    # most specific layer involved (the command line).
    assert _error(["supervisor.delta=0.4"], path).startswith(
        "--set supervisor.delta=0.4: supervisor.gamma: expected gamma < delta")
    path.write_text("[supervisor]\ndelta = 0.0005\n")  # gamma from the defaults, delta from the file
    assert _error([], path).startswith(f"{path}: supervisor.gamma: expected gamma < delta = 0.0005")
    path.write_text("[supervisor]\nrate_hz = 5.0\n")
    assert _error([], path).startswith(f"{path}: driver.deadman_timeout_s: expected > 2 command periods")


def test_unreadable_or_invalid_files(tmp_path: Path) -> None:
    missing = tmp_path / "missing.toml"
    assert _error(path=missing) == f"{missing}: cannot read configuration: No such file or directory"
    broken = tmp_path / "broken.toml"
    broken.write_text("[supervisor\nbeta = 1\n")
    assert _error(path=broken).startswith(f"{broken}: invalid TOML: ")
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"\xff\xfe[robot]\n")
    assert _error(path=binary).startswith(f"{binary}: not UTF-8 text")
    unknown = tmp_path / "typo.toml"
    unknown.write_text("[drivr]\ncan_channel = 'can0'\n")
    assert _error(path=unknown) == f"{unknown}:1: drivr: unknown field (did you mean 'driver'?)"  # file:line


def test_parse_override() -> None:
    assert parse_override("a.b=1") == (["a", "b"], 1)
    assert parse_override("a.b = true") == (["a", "b"], True)
    assert parse_override("a.b=x y") == (["a", "b"], "x y")
    assert parse_override('a.b="q"') == (["a", "b"], "q")
    for bad in ("beta", "=1", "a..b=1", ".a=1"):
        with pytest.raises(ConfigError, match=r"expected section\.field=value"):
            parse_override(bad)


def test_command_line_arguments(tmp_path: Path) -> None:
    parser = argparse.ArgumentParser()
    add_config_arguments(parser)
    path = tmp_path / "robot.toml"
    path.write_text("[robot]\nid = 'fromfile'\n")
    argv = ["--config", str(path), "--set", "supervisor.beta=0.7", "--set", "gait.allow_reverse=false"]
    args = parser.parse_args(argv)
    cfg = config_from_args(args)
    assert (cfg.robot.id, cfg.supervisor.beta, cfg.gait.allow_reverse) == ("fromfile", 0.7, False)


def test_config_is_immutable() -> None:
    cfg = default_config()
    with pytest.raises(AttributeError):
        cfg.supervisor.beta = 3.0  # type: ignore[misc]
