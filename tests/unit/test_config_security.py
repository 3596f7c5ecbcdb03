"""``[zenoh.tls]`` and ``[zenoh.acl]``: the schema accepts a secured robot and names the field of every bad value.

Offline: the configuration loader and the entries runtime/session.py inserts for one session (no zenoh link).
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from runtime import security
from runtime.config import ConfigError, default_config, load_config
from runtime.session import zenoh_config

REPO = Path(__file__).resolve().parents[2]
TLS = ["zenoh.connect=['tls/127.0.0.1:7447']", "router.listen=['tls/127.0.0.1:7447']", "zenoh.tls.enabled=true"]


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("certs")
    subprocess.run(
        ["sh", str(REPO / "deploy" / "make-certs.sh"), "--out", str(out), "router", "vision", "operator"],
        check=True,
        capture_output=True,
        timeout=60,
    )
    return out


def test_the_defaults_are_off_and_change_nothing() -> None:
    cfg = default_config()
    assert not cfg.zenoh.tls.enabled and not cfg.zenoh.acl.enabled
    assert cfg.zenoh.acl.operators == ("operator",) and cfg.zenoh.extra == {}
    assert security.session_entries(cfg, process="vision", role="client", connect=cfg.zenoh.connect, listen=()) == {}
    zenoh_config(cfg)  # no process name needed with TLS off (rhex-servo up --sim)


def test_a_secured_configuration_loads_and_gives_each_session_its_certificate(certs: Path) -> None:
    cfg = load_config(None, [*TLS, f"zenoh.tls.cert_dir={certs}", "zenoh.acl.enabled=true"])
    client = security.session_entries(cfg, process="vision", role="client", connect=cfg.zenoh.connect, listen=())
    assert client["transport/link/tls/connect_certificate"] == str(certs / "vision.pem")
    assert client["transport/link/tls/connect_private_key"] == str(certs / "vision.key")
    assert client["transport/link/tls/root_ca_certificate"] == str(certs / "ca.pem")
    assert "access_control" not in client and "transport/link/protocols" not in client
    router = security.session_entries(cfg, process="router", role="router", connect=(), listen=cfg.router.listen)
    assert router["access_control"] == security.access_control(cfg.robot.id)
    assert router["transport/link/protocols"] == ["tls"]
    assert router["transport/link/tls/listen_certificate"] == str(certs / "router.pem")
    tool = security.session_entries(cfg, process="goal", role="client", connect=cfg.zenoh.connect, listen=())
    assert tool["transport/link/tls/connect_certificate"] == str(certs / "operator.pem")
    zenoh_config(cfg, process="vision")
    zenoh_config(cfg, process="router", mode="router")
    # [zenoh.extra] stays the escape hatch: its entries are inserted last and win
    over = load_config(None, [*TLS, f"zenoh.tls.cert_dir={certs}", "zenoh.extra.transport/link/tls/enable_mtls=false"])
    assert over.zenoh.extra == {"transport/link/tls/enable_mtls": False}
    zenoh_config(over, process="vision")


def test_the_deployed_robot_configuration_is_secured() -> None:
    cfg = load_config(REPO / "deploy" / "etc" / "rhex-servo" / "robot.toml")
    assert cfg.zenoh.tls.enabled and cfg.zenoh.acl.enabled and cfg.zenoh.extra == {}
    assert cfg.zenoh.tls.cert_dir == "/etc/rhex-servo/certs" and not cfg.zenoh.shared_memory


@pytest.mark.parametrize(
    ("overrides", "error"),
    [
        (["zenoh.acl.enabled=true"], r"zenoh\.acl\.enabled: .*expected zenoh\.tls\.enabled = true"),
        (["zenoh.tls.enabled=true"], r"zenoh\.connect: with zenoh\.tls enabled every endpoint must be tls/"),
        (
            ["zenoh.connect=['tls/127.0.0.1:7447']", "zenoh.tls.enabled=true"],
            r"router\.listen: .* got \[\"tcp/127\.0\.0\.1:7447\"\]",
        ),
        ([*TLS, "router.connect=['tcp/10.0.0.2:7447']"], r"router\.connect: .*tls/HOST:PORT"),
        ([*TLS, "zenoh.mode=peer", "zenoh.listen=['udp/0.0.0.0:7448']"], r"zenoh\.listen: .*tls/HOST:PORT"),
        ([*TLS, "zenoh.tls.cert_dir="], r"zenoh\.tls\.cert_dir: expected the certificate directory"),
        (["zenoh.tls.root_ca=a\nb"], r"zenoh\.tls\.root_ca: expected a file system path"),
        (["zenoh.tls.identity=vision/x"], r"zenoh\.tls\.identity: expected str matching"),
        (["zenoh.tls.enabled=1"], r"zenoh\.tls\.enabled: expected bool"),
        (["zenoh.tls.verify_name_on_connect=maybe"], r"zenoh\.tls\.verify_name_on_connect: expected bool"),
        (["zenoh.tls.plain_endpoints=['nowhere']"], r"zenoh\.tls\.plain_endpoints\[0\]: expected str matching"),
        (["zenoh.tls.certfile=x"], r"zenoh\.tls\.certfile: unknown field \(did you mean 'certificate'\?\)"),
        (["zenoh.acl.operators=['supervisor']"], r"zenoh\.acl\.operators: expected certificate names of their own"),
        (["zenoh.acl.operators=['op', 'op']"], r"zenoh\.acl\.operators: expected each name once"),
        (["zenoh.acl.operators=['two words']"], r"zenoh\.acl\.operators\[0\]: expected str matching"),
        (["zenoh.acl.enable=true"], r"zenoh\.acl\.enable: unknown field \(did you mean 'enabled'\?\)"),
        (
            [*TLS, "zenoh.acl.enabled=true", "zenoh.tls.plain_endpoints=['unixsock-stream/x.sock']"],
            r"zenoh\.tls\.plain_endpoints: expected none with zenoh\.acl enabled",
        ),
        (["zenoh.tls=true"], r"zenoh\.tls: expected a table"),
    ],
)
def test_each_bad_field_is_named(overrides: list[str], error: str) -> None:
    with pytest.raises(ConfigError, match=error):
        load_config(None, overrides)


def test_plain_endpoints_are_exempt_only_when_listed(certs: Path) -> None:
    sock = "unixsock-stream/observer.sock"
    base = [*TLS, f"zenoh.tls.cert_dir={certs}", f"router.listen=['tls/127.0.0.1:7447', '{sock}']"]
    with pytest.raises(ConfigError, match=r"router\.listen: .*unixsock-stream/observer\.sock"):
        load_config(None, base)
    cfg = load_config(None, [*base, f"zenoh.tls.plain_endpoints=['{sock}']"])
    entries = security.session_entries(cfg, process="router", role="router", connect=(), listen=cfg.router.listen)
    assert entries["transport/link/protocols"] == ["tls", "unixsock-stream"]


def test_unreadable_certificates_are_a_configuration_error_at_start(tmp_path: Path, certs: Path) -> None:
    cfg = load_config(None, [*TLS, f"zenoh.tls.cert_dir={tmp_path}"])  # loads: files are checked at start
    with pytest.raises(ConfigError, match=rf"^zenoh\.tls\.root_ca: cannot read {tmp_path}/ca\.pem"):
        zenoh_config(cfg, process="vision")
    (tmp_path / "ca.pem").write_bytes((certs / "ca.pem").read_bytes())
    (tmp_path / "vision.pem").write_bytes((certs / "vision.pem").read_bytes())
    with pytest.raises(ConfigError, match=rf"^zenoh\.tls\.private_key: cannot read {tmp_path}/vision\.key"):
        zenoh_config(cfg, process="vision")
    with pytest.raises(ConfigError, match=r"^zenoh\.tls\.identity: this session was opened without a process name"):
        zenoh_config(cfg)  # TLS on, and neither a process name nor an identity: no certificate is guessed
