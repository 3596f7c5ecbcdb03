"""deploy/: the systemd units pass ``systemd-analyze verify``, are hardened, run what they say, and install.sh works.

systemd is installed here but is not PID 1, so ``systemd-analyze`` runs against a temporary root: the host's
unit directory copied in (for sysinit.target & co.), our units in its /etc/systemd/system, and executable
stubs at /opt/rhex-servo/bin/{rhex-servo,python} (verify insists that ExecStart's binary exists). The real
unit files are copied unchanged. Their ExecStart lines are then run through our own configuration loader,
with ``%d`` standing for a credentials directory holding real certificates, to show that the arguments
systemd would pass give a valid configuration with the intended TLS identity and, for the router, the ACL.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from runtime import cli, keys, security
from runtime.config import load_config
from runtime.session import zenoh_config

REPO = Path(__file__).resolve().parents[2]
DEPLOY = REPO / "deploy"
UNITS_DIR = DEPLOY / "systemd"
ROBOT_TOML = DEPLOY / "etc" / "rhex-servo" / "robot.toml"
SERVICES = sorted(UNITS_DIR.glob("*.service"))
ONBOARD = ("router", "capture", "vision", "pose", "supervisor", "driver", "telemetry")
BIN = "/opt/rhex-servo/bin/rhex-servo"

HARDENING = {
    "Group": "rhex-servo",
    "NoNewPrivileges": "yes",
    "CapabilityBoundingSet": "",
    "ProtectSystem": "strict",
    "ProtectHome": "yes",
    "PrivateTmp": "yes",
    "MemoryDenyWriteExecute": "yes",
    "SystemCallFilter": "@system-service",
    "SystemCallArchitectures": "native",
    "RestrictNamespaces": "yes",
    "RestrictSUIDSGID": "yes",
    "LockPersonality": "yes",
    "ProtectKernelTunables": "yes",
    "ProtectKernelModules": "yes",
    "ProtectControlGroups": "yes",
    "RemoveIPC": "yes",
}


def parse_unit(path: Path) -> dict[str, dict[str, list[str]]]:
    """systemd's syntax as far as our units use it: sections, repeated keys, backslash continuations."""
    sections: dict[str, dict[str, list[str]]] = {}
    current: dict[str, list[str]] | None = None
    pending = ""
    for raw in path.read_text().splitlines():
        line = pending + raw.strip()
        pending = ""
        if not line or line.startswith(("#", ";")):
            continue
        if line.endswith("\\"):
            pending = line[:-1] + " "
            continue
        if line.startswith("[") and line.endswith("]"):
            current = sections.setdefault(line[1:-1], {})
            continue
        assert current is not None, f"{path.name}: {line!r} outside a section"
        k, _, v = line.partition("=")
        current.setdefault(k.strip(), []).append(v.strip())
    return sections


def process_of(unit: Path) -> str:
    """rhex-servo-sim-robot.service → sim_robot (the process and certificate name)."""
    return unit.name.removeprefix("rhex-servo-").removesuffix(".service").replace("-", "_")


def user_of(unit: Path) -> str:
    """rhex-servo-sim-robot.service → rhex-sim-robot (the unit's own system user, deploy/sysusers.d)."""
    return "rhex-" + unit.name.removeprefix("rhex-servo-").removesuffix(".service")


@pytest.fixture(scope="module")
def verify_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    if shutil.which("systemd-analyze") is None:
        pytest.skip("systemd-analyze is not installed (package systemd)")
    host_units = next((p for p in (Path("/usr/lib/systemd/system"), Path("/lib/systemd/system")) if p.is_dir()), None)
    if host_units is None:
        pytest.skip("no host unit directory (/usr/lib/systemd/system) to verify dependencies against")
    root = tmp_path_factory.mktemp("root")
    shutil.copytree(host_units, root / "usr/lib/systemd/system", symlinks=True)
    (root / "etc/systemd/system").mkdir(parents=True)
    for unit in UNITS_DIR.iterdir():
        shutil.copy2(unit, root / "etc/systemd/system" / unit.name)
    stub_dir = root / "opt/rhex-servo/bin"
    stub_dir.mkdir(parents=True)
    for name in ("rhex-servo", "python"):
        (stub_dir / name).write_text("#!/bin/sh\nexit 0\n")
        (stub_dir / name).chmod(0o755)
    return root


def test_the_units_are_the_processes() -> None:
    names = {process_of(u) for u in SERVICES}
    assert names == {*ONBOARD, "sim_robot"}
    assert names <= set(keys.PROCESSES)
    target = parse_unit(UNITS_DIR / "rhex-servo.target")
    wanted = " ".join(target["Unit"]["Wants"]).split()
    assert sorted(wanted) == sorted(f"rhex-servo-{n}.service" for n in ONBOARD)  # not the simulated robot


def test_systemd_analyze_verify_accepts_every_unit(verify_root: Path) -> None:
    names = [u.name for u in SERVICES] + ["rhex-servo.target"]
    proc = subprocess.run(
        ["systemd-analyze", "verify", "--man=no", "--generators=no", f"--root={verify_root}", *names],
        cwd=verify_root / "etc/systemd/system",
        capture_output=True,
        text=True,
        timeout=60,
    )
    # verify exits 0 on unknown keys and unparsable values, but prints them: any output is a failure.
    assert proc.returncode == 0 and not proc.stderr.strip() and not proc.stdout.strip(), proc.stderr + proc.stdout


def test_systemd_analyze_verify_catches_a_broken_unit(verify_root: Path, tmp_path: Path) -> None:
    """The check above can fail: a misspelt key and a missing binary are reported."""
    unit = verify_root / "etc/systemd/system/rhex-servo-broken.service"
    unit.write_text((UNITS_DIR / "rhex-servo-pose.service").read_text().replace("WatchdogSec=5", "WatchdogSecs=5"))
    try:
        proc = subprocess.run(
            ["systemd-analyze", "verify", "--man=no", "--generators=no", f"--root={verify_root}", unit.name],
            cwd=unit.parent,
            capture_output=True,
            text=True,
            timeout=60,
        )
    finally:
        unit.unlink()
    assert "Unknown key 'WatchdogSecs'" in proc.stderr


def test_security_exposure_is_low(verify_root: Path) -> None:
    scores = {}
    for unit in SERVICES:
        proc = subprocess.run(
            ["systemd-analyze", "security", "--offline=true", f"--root={verify_root}", "--no-pager", unit.name],
            cwd=verify_root / "etc/systemd/system",
            capture_output=True,
            text=True,
            timeout=60,
        )
        if "--offline" in proc.stderr and "unrecognized" in proc.stderr:
            pytest.skip("this systemd-analyze has no --offline security review (systemd < 250)")
        m = re.search(r"Overall exposure level for \S+: (\d+\.\d+)", proc.stdout)
        assert m, proc.stdout + proc.stderr
        scores[unit.name] = float(m.group(1))
    print(f"\nexposure: {scores}")
    assert max(scores.values()) <= 2.0, scores  # systemd's scale: 0 = locked down, 10 = unprotected; < 2 is "OK"


@pytest.mark.parametrize("unit", SERVICES, ids=lambda p: p.name)
def test_unit_is_notify_watchdog_restart_and_hardened(unit: Path) -> None:
    u = parse_unit(unit)
    svc, head = u["Service"], u["Unit"]
    one = {k: v[-1] for k, v in svc.items()}
    assert one["Type"] == "notify" and one["NotifyAccess"] == "main"
    watchdog_s = float(one["WatchdogSec"])
    assert 1 <= watchdog_s <= 10  # Node feeds WATCHDOG=1 every WatchdogSec/4 while the loop is healthy
    assert one["Restart"] == "on-failure" and one["RestartPreventExitStatus"] == "2"
    assert float(one["RestartSec"].removesuffix("ms").removesuffix("s")) > 0
    assert int(head["StartLimitBurst"][-1]) >= 3 and int(head["StartLimitIntervalSec"][-1]) >= 10
    for key, value in HARDENING.items():
        assert value in svc.get(key, []), f"{unit.name}: {key}={value} missing"
    assert "~@privileged" in svc["SystemCallFilter"]
    families = set(one["RestrictAddressFamilies"].split())
    name = process_of(unit)
    needs_can = name in ("driver", "sim_robot")
    assert families == {"AF_UNIX", "AF_INET", "AF_INET6", "AF_NETLINK"} | ({"AF_CAN"} if needs_can else set())
    if name == "capture":
        assert one["DevicePolicy"] == "closed" and svc["DeviceAllow"] == ["char-video4linux rw"]
        assert one["SupplementaryGroups"] == "video" and one["PrivateDevices"] == "no"
    elif name == "router":  # the PM QoS request it holds for the stack ([runtime] cpu_dma_latency_us)
        assert one["DevicePolicy"] == "closed" and svc["DeviceAllow"] == ["/dev/cpu_dma_latency w"]
        assert one["PrivateDevices"] == "no"
    else:
        assert one["PrivateDevices"] == "yes" and "DeviceAllow" not in svc
    if name == "telemetry":
        assert one["ReadWritePaths"] == "/var/lib/rhex-servo/recordings"
        assert one["StateDirectory"] == "rhex-servo/recordings"
    else:
        assert "ReadWritePaths" not in svc
    if name == "router":
        assert "After" not in head or "rhex-servo-router.service" not in head["After"][0]
        assert "IPAddressDeny" not in svc  # the router alone may talk to a ground station
    else:
        assert "rhex-servo-router.service" in head["After"][0].split()
        assert "rhex-servo-router.service" in head["Wants"][0].split()
        assert one["IPAddressDeny"] == "any" and one["IPAddressAllow"] == "localhost"
    if name == "sim_robot":
        assert "PartOf" not in head  # a bench tool: never started with the robot's target
    else:
        assert head["PartOf"] == ["rhex-servo.target"]


def _exec_start(unit: Path) -> list[str]:
    words = parse_unit(unit)["Service"]["ExecStart"][-1].split()
    assert not [w for w in words if w[:1] in "\"'"], "a quoted word: systemd and this test would split it differently"
    return words


def _credentials(tmp_path: Path) -> Path:
    creds = tmp_path / "credentials"
    subprocess.run(["sh", str(DEPLOY / "make-certs.sh"), "--out", str(creds)], check=True, capture_output=True)
    return creds


@pytest.mark.parametrize("unit", SERVICES, ids=lambda p: p.name)
def test_exec_start_runs_the_process_with_its_certificate(unit: Path, tmp_path_factory: pytest.TempPathFactory) -> None:
    name = process_of(unit)
    words = _exec_start(unit)
    command = unit.name.removeprefix("rhex-servo-").removesuffix(".service")
    assert words[:4] == [BIN, command, "--config", "/etc/rhex-servo/robot.toml"]
    assert command in cli.COMMANDS
    expected = security.unit_arguments(name)
    assert words[4 : 4 + len(expected)] == expected  # exactly what runtime/security.py builds
    assert expected == ["--set=zenoh.tls.cert_dir=%d", f"--set=zenoh.tls.identity={name}"]
    assert not [w for w in words if "zenoh.extra" in w], "TLS and ACL come from [zenoh.tls]/[zenoh.acl] now"
    svc = parse_unit(unit)["Service"]
    assert sorted(svc["LoadCredential"]) == sorted(
        ["ca.pem:/etc/rhex-servo/certs/ca.pem"]
        + [f"{name}.{ext}:/etc/rhex-servo/certs/{name}.{ext}" for ext in ("pem", "key")]
    )
    assert "ExecStartPre" not in svc and "EnvironmentFile" not in svc  # the router derives its ACL itself
    # What systemd would run, with %d = a credentials directory holding real certificates.
    cred_dir = tmp_path_factory.getbasetemp() / "credentials"
    if not cred_dir.exists():
        cred_dir = _credentials(tmp_path_factory.getbasetemp())
    env = {"INVOCATION_ID": "0123456789abcdef0123456789abcdef"}
    argv = [re.sub(r"\$\{(\w+)\}", lambda m: env[m.group(1)], w.replace("%d", str(cred_dir))) for w in words]
    overrides = [a.removeprefix("--set=") for a in argv[4:] if a.startswith("--set=")]
    cfg = load_config(ROBOT_TOML, overrides)
    assert cfg.zenoh.tls.enabled and cfg.zenoh.acl.enabled and cfg.zenoh.extra == {}
    assert cfg.zenoh.tls.cert_dir == str(cred_dir) and cfg.zenoh.tls.identity == name
    role: security.Role = "router" if name == "router" else "client"
    entries = security.session_entries(
        cfg,
        process=None,  # the unit names its certificate itself: no process name needed
        role=role,
        connect=cfg.router.connect if role == "router" else cfg.zenoh.connect,
        listen=cfg.router.listen if role == "router" else (),
    )
    assert entries["transport/link/tls/connect_certificate"] == str(cred_dir / f"{name}.pem")
    assert entries["transport/link/tls/connect_private_key"] == str(cred_dir / f"{name}.key")
    assert entries["transport/link/tls/root_ca_certificate"] == str(cred_dir / "ca.pem")
    assert entries["transport/link/tls/enable_mtls"] is True
    zenoh_config(cfg, mode="router" if name == "router" else None)  # zenoh accepts every entry
    if name == "router":
        assert entries["access_control"] == security.access_control(cfg.robot.id)
        assert entries["transport/link/protocols"] == ["tls"]
    else:
        assert "access_control" not in entries
    assert all(e.startswith("tls/") for e in (*cfg.zenoh.connect, *cfg.router.listen))
    if name == "telemetry":
        assert "--record=/var/lib/rhex-servo/recordings/telemetry-${INVOCATION_ID}.rrd" in words


def test_every_unit_runs_as_its_own_user_in_the_shared_group() -> None:
    users = {u.name: parse_unit(u)["Service"]["User"] for u in SERVICES}
    assert all(len(v) == 1 for v in users.values()), users
    assert {n: v[0] for n, v in users.items()} == {u.name: user_of(u) for u in SERVICES}
    assert len({v[0] for v in users.values()}) == len(SERVICES)  # no two units share a user
    declared = {}
    for line in (DEPLOY / "sysusers.d" / "rhex-servo.conf").read_text().splitlines():
        fields = line.split()
        if fields[:1] == ["u"]:
            declared[fields[1]] = fields[2]
    assert declared == {user_of(u): "-:rhex-servo" for u in SERVICES}  # primary group rhex-servo


def test_robot_config_is_the_robot() -> None:
    cfg = load_config(ROBOT_TOML)
    assert (cfg.driver.can_interface, cfg.driver.can_channel) == ("socketcan", "can0")
    assert (cfg.capture.source, cfg.capture.device) == ("v4l2", "/dev/video0")
    assert cfg.vision.camera_calibration_path.startswith("/etc/rhex-servo/calibration/")
    assert cfg.vision.color_table_path.startswith("/etc/rhex-servo/calibration/")
    assert cfg.zenoh.mode == "client" and cfg.zenoh.connect == ("tls/127.0.0.1:7447",)


def _tree(root: Path) -> dict[str, int]:
    return {str(p.relative_to(root)): p.stat().st_mode & 0o777 for p in sorted(root.rglob("*"))}


def _install(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["sh", str(DEPLOY / "install.sh"), *args], capture_output=True, text=True, timeout=120)


KEYS = (*ONBOARD, "sim_robot")
"""The processes whose units have a key of their own (operator's key is for a person: root only)."""


def test_install_dry_run_changes_nothing_and_a_staged_install_is_idempotent(tmp_path: Path) -> None:
    dry = _install("--prefix", str(tmp_path / "dry"), "--dry-run")
    assert dry.returncode == 0, dry.stderr
    assert not (tmp_path / "dry").exists()
    assert "+ python3 -m venv" in dry.stdout and "pip install" in dry.stdout and "make-certs.sh" in dry.stdout
    assert f"+ systemd-sysusers --root={tmp_path / 'dry'} " in dry.stdout
    assert f"+ systemd-tmpfiles --create --root={tmp_path / 'dry'} " in dry.stdout
    stage = tmp_path / "stage"
    first = _install("--prefix", str(stage), "--no-venv")
    assert first.returncode == 0, first.stderr
    tree = _tree(stage)
    owned = os.geteuid() == 0  # as root, install.sh applies sysusers.d and tmpfiles.d to the staging root
    key_mode = 0o400 if owned else 0o600
    expected_files = {
        **{f"etc/systemd/system/{u.name}": 0o644 for u in UNITS_DIR.iterdir()},
        "etc/rhex-servo/robot.toml": 0o640 if owned else 0o644,
        "etc/rhex-servo/certs/ca.pem": 0o644,
        "etc/rhex-servo/certs/ca.key": 0o600,
        **{f"etc/rhex-servo/certs/{n}.pem": 0o644 for n in (*KEYS, "operator")},
        **{f"etc/rhex-servo/certs/{n}.key": key_mode for n in KEYS},
        "etc/rhex-servo/certs/operator.key": 0o600,
        "usr/lib/tmpfiles.d/rhex-servo.conf": 0o644,
        "usr/lib/sysusers.d/rhex-servo.conf": 0o644,
        "etc/systemd/network/80-can0.network": 0o644,
    }
    for path, mode in expected_files.items():
        assert tree.get(path) == mode, (path, oct(tree.get(path, 0)))
    assert tree["etc/rhex-servo/certs"] == (0o750 if owned else 0o700) and "etc/rhex-servo/calibration" in tree
    assert (stage / "etc/rhex-servo/robot.toml").read_bytes() == ROBOT_TOML.read_bytes()
    # a second run changes nothing and keeps the robot's own configuration and certificates
    robot = stage / "etc/rhex-servo/robot.toml"
    robot.write_text(robot.read_text().replace('id = "rhex1"', 'id = "rhex7"'))
    cert_before = (stage / "etc/rhex-servo/certs/supervisor.pem").read_bytes()
    passwd_before = (stage / "etc/passwd").read_text() if owned else ""
    second = _install("--prefix", str(stage), "--no-venv")
    assert second.returncode == 0, second.stderr
    assert "made " not in second.stdout and "install -D" not in second.stdout
    assert "Creating " not in second.stderr  # systemd-sysusers: every user already there
    assert 'id = "rhex7"' in robot.read_text()
    assert (stage / "etc/rhex-servo/robot.toml.dist").read_bytes() == ROBOT_TOML.read_bytes()
    assert (stage / "etc/rhex-servo/certs/supervisor.pem").read_bytes() == cert_before
    assert set(_tree(stage)) == set(tree) | {"etc/rhex-servo/robot.toml.dist"}
    if owned:
        assert (stage / "etc/passwd").read_text() == passwd_before


def _accounts(root: Path) -> tuple[dict[str, tuple[int, int]], dict[int, set[str]]]:
    """The staging root's users (name → uid, primary gid) and group members (gid → user names)."""
    users = {}
    for line in (root / "etc/passwd").read_text().splitlines():
        name, _, uid, gid, *_ = line.split(":")
        users[name] = (int(uid), int(gid))
    members: dict[int, set[str]] = {}
    for line in (root / "etc/group").read_text().splitlines():
        _, _, gid, names = line.split(":")
        members[int(gid)] = {n for n in names.split(",") if n}
    return users, members


def _may(path: Path, user: str, users: dict[str, tuple[int, int]], members: dict[int, set[str]], bit: int) -> bool:
    """Whether ``user`` (not root) has permission ``bit`` (4 read, 1 search) on ``path`` by its mode bits."""
    st = path.stat()
    uid, gid = users[user]
    groups = {gid} | {g for g, names in members.items() if user in names}
    if st.st_uid == uid:
        return bool(st.st_mode >> 6 & bit)
    if st.st_gid in groups:
        return bool(st.st_mode >> 3 & bit)
    return bool(st.st_mode & bit)


def _readers(path: Path, root: Path, users: dict[str, tuple[int, int]], members: dict[int, set[str]]) -> set[str]:
    """The unit users that can read ``path``: read on the file and search on every directory above it."""
    out = set()
    for user in users:
        dirs = [p for p in path.parents if p != root and root in p.parents]
        if all(_may(d, user, users, members, 1) for d in dirs) and _may(path, user, users, members, 4):
            out.add(user)
    return out


def test_each_units_key_is_readable_by_its_own_user_alone(tmp_path: Path) -> None:
    """What install.sh sets (sysusers.d + make-certs.sh + tmpfiles.d), applied to a staging root and read back:
    each unit's private key is readable by that unit's user and by no other unit; the certificates, the CA
    and robot.toml by every unit; the CA's key and the operator's key by none."""
    if os.geteuid() != 0:
        pytest.skip("install.sh sets owners only as root (else the target's boot does): nothing to check here")
    stage = tmp_path / "stage"
    proc = _install("--prefix", str(stage), "--no-venv")
    assert proc.returncode == 0, proc.stderr
    users, members = _accounts(stage)
    unit_users = {user_of(u) for u in SERVICES}
    assert unit_users <= set(users)
    units_only = {n: users[n] for n in unit_users}
    certs = stage / "etc/rhex-servo/certs"
    for unit in SERVICES:
        key = certs / f"{process_of(unit)}.key"
        assert _readers(key, stage, units_only, members) == {user_of(unit)}, key.name
        assert key.stat().st_uid == users[user_of(unit)][0] and key.stat().st_mode & 0o777 == 0o400
    for shared in (certs / "ca.pem", *(certs / f"{process_of(u)}.pem" for u in SERVICES), certs.parent / "robot.toml"):
        assert _readers(shared, stage, units_only, members) == unit_users, shared.name
    for secret in ("ca.key", "operator.key"):
        assert _readers(certs / secret, stage, units_only, members) == set(), secret
    # the check above can fail: a key left as make-certs.sh writes it (root, 0600) is nobody's
    (certs / "vision.key").chmod(0o644)
    assert _readers(certs / "vision.key", stage, units_only, members) == unit_users


def test_certificates_have_the_process_names_and_the_router_its_addresses(tmp_path: Path) -> None:
    creds = _credentials(tmp_path)
    for name in (*ONBOARD, "sim_robot", "operator"):
        text = subprocess.run(
            ["openssl", "x509", "-in", str(creds / f"{name}.pem"), "-noout", "-subject", "-ext", "subjectAltName"],
            capture_output=True,
            text=True,
            check=False,
        ).stdout
        assert re.search(rf"subject=\s*CN\s*=\s*{name}\b", text), text
        if name == "router":
            assert "DNS:localhost" in text and "IP Address:127.0.0.1" in text
    verify = subprocess.run(
        ["openssl", "verify", "-CAfile", str(creds / "ca.pem"), *[str(p) for p in sorted(creds.glob("[!c]*.pem"))]],
        capture_output=True,
        text=True,
    )
    assert verify.returncode == 0, verify.stdout + verify.stderr


MDWE_PROBE = """
import ctypes, mmap, sys
libc = ctypes.CDLL(None, use_errno=True)
if libc.prctl(65, 1, 0, 0, 0) != 0:  # PR_SET_MDWE, PR_MDWE_REFUSE_EXEC_GAIN
    sys.exit(77)
try:
    mmap.mmap(-1, 4096, prot=mmap.PROT_READ | mmap.PROT_WRITE | mmap.PROT_EXEC)
    sys.exit("W+X mapping allowed: MDWE not in force")
except OSError:
    pass
import numpy as np, cv2, msgspec, zenoh, rerun  # every native library a process loads
img = np.random.default_rng(0).integers(0, 255, (480, 640, 3), dtype=np.uint8)
cv2.connectedComponentsWithStats(cv2.inRange(cv2.cvtColor(img, cv2.COLOR_BGR2HSV), (0, 0, 0), (90, 255, 255)))
c = zenoh.Config()
c.insert_json5("mode", '"peer"'); c.insert_json5("scouting/multicast/enabled", "false")
c.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
s = zenoh.open(c); s.put("probe", b"x"); s.close()
rec = rerun.RecordingStream("mdwe-probe"); rec.log("p", rerun.Points2D([[0, 0]]))
print("ok")
"""


def test_native_libraries_run_with_memory_deny_write_execute() -> None:
    """MemoryDenyWriteExecute=yes is safe: the kernel's equivalent (PR_SET_MDWE) lets every library run."""
    proc = subprocess.run([sys.executable, "-c", MDWE_PROBE], capture_output=True, text=True, timeout=120, cwd=REPO)
    if proc.returncode == 77:
        pytest.skip(f"PR_SET_MDWE unsupported by this kernel ({os.uname().release}; needs Linux ≥ 6.3)")
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr[-2000:]
