"""The configuration schema is the one declaration of every knob: the committed defaults file and reference are
generated from it, every knob is documented, unknown keys are named with their file, line and nearest key, and
each kind of constraint is reported from the declaration (runtime/config.py)."""

from __future__ import annotations

import tomllib
from pathlib import Path

import msgspec
import pytest

from runtime import cli
from runtime.config import (
    UNIT_SUFFIXES,
    ConfigError,
    RobotConfig,
    RuleError,
    default_config,
    iter_knobs,
    iter_sections,
    key_lines,
    load_config,
    read_defaults,
)

REPO = Path(__file__).resolve().parents[2]
DEFAULTS_FILE = REPO / "runtime" / "defaults" / "robot.toml"
DOCS_FILE = REPO / "docs" / "config.md"
DEAD = ("driver.dbc_path", "sim_robot.camera_rate_hz", "sim_robot.pitch_frequency_hz")


def _cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = cli.main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def _error(path: Path | None = None, overrides: list[str] | None = None) -> str:
    with pytest.raises(ConfigError) as info:
        load_config(path, overrides or [])
    return str(info.value)


# ---------------------------------------------------------------------------------------------------------
# the generated files


@pytest.mark.parametrize(
    ("action", "committed"), [("defaults", DEFAULTS_FILE), ("docs", DOCS_FILE)], ids=["robot.toml", "config.md"]
)
def test_the_committed_file_is_the_generated_one(
    capsys: pytest.CaptureFixture[str], action: str, committed: Path
) -> None:
    code, out, err = _cli(capsys, "config", action)
    assert (code, err) == (0, "")
    relative = committed.relative_to(REPO)
    assert committed.read_text(encoding="utf-8") == out, (
        f"{relative} is out of date with runtime/config.py: regenerate it with "
        f"`.venv/bin/rhex-servo config {action} > {relative}`"
    )


def test_the_defaults_file_reads_back_as_the_defaults() -> None:
    assert tomllib.loads(DEFAULTS_FILE.read_text(encoding="utf-8")) == read_defaults()
    assert load_config(DEFAULTS_FILE) == default_config() == RobotConfig()


def test_the_defaults_file_comments_each_knob_with_doc_unit_and_range() -> None:
    text = DEFAULTS_FILE.read_text(encoding="utf-8")
    assert "lease_s = 1.0                      # link lease: " in text
    assert "[s; 0.1 <= x <= 600]" in text
    assert 'log_level = "info"                 # least severe level logged [debug | error | info | warning]' in text
    assert "speeds_mps = [0.0, 0.1, 0.2, 0.3]  # forward speed of each level" in text
    assert "[m/s; 2-16 items, each x >= 0]" in text
    assert "\n[zenoh.tls]" in text and "\n[zenoh.extra]" in text


def test_the_reference_has_a_row_per_knob_and_a_heading_per_section() -> None:
    text = DOCS_FILE.read_text(encoding="utf-8")
    for path, _cls in iter_sections():
        assert f"\n## `[{path}]`\n" in text, path
    rows = [line for line in text.splitlines() if line.startswith("| `")]
    assert len(rows) == len(list(iter_knobs()))
    assert "| `beta` | float |  | x > 0 | `2.0` | eq. 61-63 regulation gain |" in rows
    assert "| `lease_s` | float | s | 0.1 <= x <= 600 | `1.0` |" in text
    assert "| `goal` | [float × 3] | m, m, rad |  | `[0.0, -1.6, 0.0]` |" in text
    assert "| `can_bitrate` | int | bit/s | 10000 <= x <= 8000000 | `500000` |" in text


def test_config_show_prints_the_layers_as_toml_that_loads_back(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    code, out, err = _cli(capsys, "config", "show", "--set", "supervisor.beta=0.5", "--set", "robot.id=rhex9")
    assert (code, err) == (0, "")
    assert out.startswith("# rhex-servo configuration: defaults < --set supervisor.beta=0.5 < --set robot.id=rhex9\n")
    shown = tmp_path / "shown.toml"
    shown.write_text(out)
    cfg = load_config(shown)
    assert (cfg.supervisor.beta, cfg.robot.id) == (0.5, "rhex9")
    assert cfg == load_config(None, ["supervisor.beta=0.5", "robot.id=rhex9"])
    code, out, err = _cli(capsys, "config", "show", "--set", "supervisor.bta=1")
    assert (code, out) == (2, "")
    assert err == "rhex-servo config: --set supervisor.bta=1: supervisor.bta: unknown field (did you mean 'beta'?)\n"


# ---------------------------------------------------------------------------------------------------------
# the declarations


def test_every_knob_has_a_default_and_a_one_line_doc() -> None:
    knobs = list(iter_knobs())
    assert {p.split(".")[0] for p, _ in knobs} >= {"robot", "zenoh", "supervisor", "driver", "telemetry"}
    for path, k in knobs:
        assert k.doc and "\n" not in k.doc and k.doc == k.doc.strip(), path
    for path, cls in iter_sections():
        assert cls.__doc__ and cls.__doc__.strip(), path


def test_units_come_from_the_name_unless_declared() -> None:
    knobs = dict(iter_knobs())
    assert knobs["zenoh.lease_s"].unit == "s" and knobs["runtime.cpu_dma_latency_us"].unit == "µs"
    assert knobs["gait.speeds_mps"].unit == "m/s" and knobs["supervisor.edge_turn_radps"].unit == "rad/s"
    assert knobs["telemetry.memory_limit_mb"].unit == "MiB" and knobs["camera.width_px"].unit == "px"
    assert knobs["driver.can_bitrate"].unit == "bit/s" and knobs["supervisor.goal"].unit == "m, m, rad"
    assert knobs["supervisor.beta"].unit == "" and knobs["landmark.beacon_colors_bgr"].unit == ""
    for path, k in knobs.items():  # a unit is said once: by the suffix, or declared for a name without one
        suffix = k.name.rpartition("_")[2] if "_" in k.name else ""
        assert not (k.declared_unit and suffix in UNIT_SUFFIXES), path


def test_the_dead_fields_are_gone() -> None:
    knobs = dict(iter_knobs())
    for path in DEAD:
        section, _, name = path.partition(".")
        assert path not in knobs and name not in read_defaults()[section]
        message = _error(overrides=[f"{path}=1"])
        assert message.startswith(f"--set {path}=1: {path}: unknown field"), message
    for text in (DEFAULTS_FILE.read_text(), DOCS_FILE.read_text(),
                 (REPO / "deploy" / "etc" / "rhex-servo" / "robot.toml").read_text()):
        for path in DEAD:
            assert path.partition(".")[2] not in text


# ---------------------------------------------------------------------------------------------------------
# unknown keys: file, line, nearest key


def test_an_unknown_key_names_its_file_line_and_the_nearest_key(tmp_path: Path) -> None:
    path = tmp_path / "robot.toml"
    path.write_text('# my robot\n[robot]\nid = "rhex2"\n\n[supervisor]\nrate_hz = 30.0\nbta = 1.5\n')
    assert _error(path) == f"{path}:7: supervisor.bta: unknown field (did you mean 'beta'?)"
    path.write_text('[zenoh]\nmode = "client"\n\n[zenoh.tls]   # TLS\nenabled = false\ncertfile = "x"\n')
    assert _error(path) == f"{path}:6: zenoh.tls.certfile: unknown field (did you mean 'certificate'?)"
    path.write_text('[zenoh]\nmode = "client"\ntls.certfile = "x"\n')  # a dotted key
    assert _error(path) == f"{path}:3: zenoh.tls.certfile: unknown field (did you mean 'certificate'?)"
    path.write_text("[supervisor]\nbeta = 1.0\n\n[drivr]\ncan_channel = 'can0'\n")
    assert _error(path) == f"{path}:4: drivr: unknown field (did you mean 'driver'?)"
    path.write_text("supervisor = { beta = 1.0, bta = 2.0 }\n")  # inline table: the line of its key
    assert _error(path) == f"{path}:1: supervisor.bta: unknown field (did you mean 'beta'?)"
    path.write_text("[supervisor]\ndeadman_timeout_s = 0.2\n")  # right name, wrong section
    assert _error(path) == (
        f"{path}:2: supervisor.deadman_timeout_s: unknown field (did you mean 'driver.deadman_timeout_s'?)")
    path.write_text("[capture]\nsource = 'v4l2'\n[robot]\nrate_hz = 3\n")  # a name in two sections
    assert _error(path) == (
        f"{path}:4: robot.rate_hz: unknown field (did you mean 'capture.rate_hz' or 'supervisor.rate_hz'?)")
    path.write_text("[supervisor]\nwhatever = 1\n")
    assert _error(path).startswith(f"{path}:2: supervisor.whatever: unknown field (known: rate_hz, goal, ")


def test_an_unknown_set_key_names_the_argument_and_the_nearest_key() -> None:
    assert _error(overrides=["gait.speed_mps=[0.0, 0.1]"]) == (
        "--set gait.speed_mps=[0.0, 0.1]: gait.speed_mps: unknown field (did you mean 'speeds_mps'?)")
    assert _error(overrides=["zenoh.tls.enable=true"]) == (
        "--set zenoh.tls.enable=true: zenoh.tls.enable: unknown field (did you mean 'enabled'?)")


def test_key_lines_finds_headers_plain_dotted_and_quoted_keys() -> None:
    text = "\n".join([
        "# comment = not a key",                  # 1
        "[zenoh]",                                # 2
        'connect = ["tcp/a:1",',                  # 3
        '  "tcp/b:2"]   # "x" = 1',               # 4
        'tls . enabled = true',                   # 5
        "[ zenoh . extra ]",                      # 6
        '"transport/link/tx/lease" = 2000',       # 7
        "['sim_robot']",                          # 8
        "start = [0.0, 0.0, 0.0]",                # 9
    ])
    assert key_lines(text) == {
        ("zenoh",): 2,
        ("zenoh", "connect"): 3,
        ("zenoh", "tls"): 5,
        ("zenoh", "tls", "enabled"): 5,
        ("zenoh", "extra"): 6,
        ("zenoh", "extra", "transport/link/tx/lease"): 7,
        ("sim_robot",): 8,
        ("sim_robot", "start"): 9,
    }


# ---------------------------------------------------------------------------------------------------------
# values: every kind of constraint is reported from the declaration


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("zenoh.lease_s=0.05", "zenoh.lease_s: expected float >= 0.1, got 0.05"),
        ("zenoh.lease_s=700", "zenoh.lease_s: expected float <= 600.0, got 700"),
        ("supervisor.phi_target=0", "supervisor.phi_target: expected float > 0.0, got 0"),
        ("supervisor.phi_target=inf", "supervisor.phi_target: expected a finite number, got inf"),
        ("supervisor.beta=true", "supervisor.beta: expected float, got true"),
        ("runtime.realtime_priority=1.0", "runtime.realtime_priority: expected int, got 1.0"),
        ("runtime.cpu_dma_latency_us=-2", "runtime.cpu_dma_latency_us: expected int >= -1, got -2"),
        ('driver.can_interface=""', 'driver.can_interface: expected str of length >= 1, got ""'),
        ("robot.id=a.b", 'robot.id: expected str matching regex ^[A-Za-z0-9_-]{1,32}$, got "a.b"'),
        ("vision.downsample=3", "vision.downsample: expected one of 1, 2, got 3"),
        ("vision.downsample=true", "vision.downsample: expected one of 1, 2, got true"),
        ("gait.speeds_mps=[0.0]", "gait.speeds_mps: expected array of length >= 2, got [0.0]"),
        (f"gait.speeds_mps=[{', '.join(map(str, range(17)))}]", "gait.speeds_mps: expected array of length <= 16"),
        ("gait.speeds_mps=[0.0, -0.1]", "gait.speeds_mps[1]: expected float >= 0.0, got -0.1"),
        ("gait.allow_reverse=[true]", "gait.allow_reverse: expected bool, got [true]"),
        ("supervisor.goal=0", "supervisor.goal: expected array, got 0"),
        ("landmark.beacon_colors_bgr=[[0,0,0],[0,0,0],[0,-1,0]]",
         "landmark.beacon_colors_bgr[2][1]: expected int >= 0, got -1"),
        ("zenoh.extra=3", "zenoh.extra: expected a table, got 3"),
    ],
)
def test_each_constraint_is_reported_from_the_declaration(override: str, message: str) -> None:
    assert _error(overrides=[override]).startswith(f"--set {override}: {message}")


def test_rules_raise_a_structured_error_that_the_loader_places() -> None:
    with pytest.raises(RuleError) as info:
        RobotConfig(supervisor=msgspec.structs.replace(RobotConfig().supervisor, rate_hz=5.0))
    rule = info.value
    assert (rule.field, rule.value, rule.related) == ("driver.deadman_timeout_s", 0.09, ("supervisor.rate_hz",))
    assert rule.expectation.startswith("expected > 2 command periods")
    assert str(rule) == f"driver.deadman_timeout_s: {rule.expectation}, got 0.09"
    # a section's rule is prefixed with its path; the blame goes to the layer that set a related field
    assert _error(overrides=["zenoh.retry_initial_s=2.0"]) == (
        "--set zenoh.retry_initial_s=2.0: zenoh.retry_max_s: expected >= retry_initial_s = 2.0, got 1.0")


def test_msgspec_conversion_still_applies_defaults_and_rules() -> None:
    """runtime/replay.py and runtime/security.py convert tables to sections with msgspec directly."""
    assert msgspec.convert({}, RobotConfig) == RobotConfig()
    assert msgspec.convert({"supervisor": {"beta": 3}}, RobotConfig).supervisor.beta == 3.0
    with pytest.raises(msgspec.ValidationError, match=r"gamma: expected gamma < delta"):
        msgspec.convert({"supervisor": {"gamma": 0.5, "delta": 0.4}}, RobotConfig)
    with pytest.raises(msgspec.ValidationError, match="dbc_path"):
        msgspec.convert({"driver": {"dbc_path": ""}}, RobotConfig)
