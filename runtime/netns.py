"""A cross-process CAN bus for tests and ``rhex-servo up --sim``: vcan0 if present, else a private netns.

The development machines' kernel is built without CAN (``ip link add dev vcan0 type vcan`` answers "Unknown
device type"; on an ordinary Linux host ``modprobe vcan`` makes vcan0), so the fallback is python-can's
``udp_multicast`` interface — which must never multicast on a real interface. It is therefore only offered
inside a network namespace that this module created (environment marker ``RHEX_PRIVATE_NETNS=1``) and
whose only interface is ``lo``, set up with a multicast route:

    unshare --net   (root)   or   unshare -rn   (ordinary user, via user namespaces)
    sh -c 'ip link set lo up && ip link set lo multicast on && ip route add 224.0.0.0/4 dev lo && exec "$@"'

Everything started inside inherits the namespace, so the driver, the twin and a sniffer share one bus that
cannot leave the host.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from drivers.can_bus import CanBusConfig

PRIVATE_NETNS_ENV = "RHEX_PRIVATE_NETNS"
TEST_MULTICAST_GROUP = "239.74.163.2"
DEFAULT_TEST_PORT = 43113
VCAN_NAME = "vcan0"
ARPHRD_CAN = 280  # /sys/class/net/<if>/type for CAN devices

#: Shell prelude run inside the fresh namespace before exec'ing the command.
LOOPBACK_PRELUDE = "ip link set lo up && ip link set lo multicast on && ip route add 224.0.0.0/4 dev lo"


class CanTestBusUnavailableError(RuntimeError):
    """No safe cross-process CAN bus here; the message names what is missing."""


def interface_names() -> list[str]:
    """Network interfaces of *this process's* namespace (if_nameindex asks the kernel, not /sys)."""
    return [name for _index, name in socket.if_nameindex()]


def vcan_available(name: str = VCAN_NAME) -> bool:
    """True if a CAN interface ``name`` exists in this namespace and is up."""
    if name not in interface_names():
        return False
    sys_dir = Path("/sys/class/net") / name
    try:
        if int((sys_dir / "type").read_text().strip()) != ARPHRD_CAN:
            return False
        return int((sys_dir / "flags").read_text().strip(), 16) & 0x1 == 1  # IFF_UP
    except (OSError, ValueError):
        return False


def in_private_netns() -> bool:
    """True inside a namespace we created: the marker is set *and* ``lo`` is the only interface."""
    return os.environ.get(PRIVATE_NETNS_ENV) == "1" and interface_names() == ["lo"]


def unshare_prefix(as_root: bool | None = None) -> list[str]:
    """``unshare --net`` as root, ``unshare -rn`` (user namespace, mapped root) otherwise."""
    root = os.geteuid() == 0 if as_root is None else as_root
    return ["unshare", "--net"] if root else ["unshare", "-rn"]


def private_netns_argv(argv: Sequence[str], as_root: bool | None = None) -> list[str]:
    """The argv that runs ``argv`` in a fresh network namespace with a multicast-capable ``lo``.

    ``argv`` is passed through ``"$@"`` untouched (no shell quoting issues); the exit code is the command's.
    """
    if not argv:
        raise ValueError("private_netns_argv needs a command")
    script = f'{LOOPBACK_PRELUDE} && exec "$@"'
    return [*unshare_prefix(as_root), "sh", "-c", script, "rhex-private-netns", *argv]


def private_netns_env(base: dict[str, str] | None = None) -> dict[str, str]:
    env = dict(os.environ if base is None else base)
    env[PRIVATE_NETNS_ENV] = "1"
    return env


@dataclass(frozen=True)
class NetnsSupport:
    """Whether a private namespace can be made here, and if not, why (naming what is missing)."""

    available: bool
    reason: str


def probe_private_netns(timeout_s: float = 10.0) -> NetnsSupport:
    """Try to make a namespace with the loopback prelude (runs ``true`` in it)."""
    for tool in ("unshare", "ip", "sh"):
        if shutil.which(tool) is None:
            return NetnsSupport(False, f"'{tool}' is not on PATH (util-linux / iproute2 needed)")
    argv = private_netns_argv(["true"])
    try:
        proc = subprocess.run(argv, capture_output=True, text=True, timeout=timeout_s, check=False)
    except (OSError, subprocess.TimeoutExpired) as e:
        return NetnsSupport(False, f"'{' '.join(argv[:2])}' failed: {e}")
    if proc.returncode != 0:
        detail = (proc.stderr or proc.stdout).strip().splitlines()
        return NetnsSupport(
            False,
            f"'{' '.join(argv[:2])}' failed (exit {proc.returncode}): {detail[-1] if detail else 'no output'}"
            " — user namespaces disabled or no CAP_SYS_ADMIN",
        )
    return NetnsSupport(True, "private network namespace available")


def run_module_with_a_can_bus(module: str, args: Sequence[str], label: str) -> int | None:
    """For a tool that needs a cross-process CAN bus: ``None`` when it can go on here (vcan0 exists, or this is
    already our private namespace); otherwise ``python -m module args`` re-run inside a fresh private namespace
    and its exit code, or 2 with a line naming what is missing when no namespace can be made."""
    if vcan_available() or in_private_netns():
        return None
    support = probe_private_netns()
    if not support.available:
        print(f"{label}: no CAN bus: {support.reason}", file=sys.stderr)
        return 2
    inner = private_netns_argv([sys.executable, "-m", module, *args])
    return subprocess.run(inner, env=private_netns_env(), check=False).returncode


def can_test_bus_config(port: int = DEFAULT_TEST_PORT) -> CanBusConfig:
    """The cross-process CAN bus to use for tests: socketcan vcan0, else udp_multicast in our netns.

    Raises :class:`CanTestBusUnavailableError` naming what is missing (never multicasts on a real interface).
    """
    if vcan_available():
        return CanBusConfig("socketcan", VCAN_NAME, source="test bus (vcan0)")
    if in_private_netns():
        return CanBusConfig(
            "udp_multicast",
            TEST_MULTICAST_GROUP,
            options={"port": port, "hop_limit": 0},
            source="test bus (udp_multicast in a private network namespace)",
        )
    names = ", ".join(interface_names())
    if os.environ.get(PRIVATE_NETNS_ENV) == "1":
        raise CanTestBusUnavailableError(
            f"{PRIVATE_NETNS_ENV}=1 but this namespace has interfaces [{names}], not only lo: "
            "refusing udp_multicast outside a private namespace"
        )
    raise CanTestBusUnavailableError(
        f"no {VCAN_NAME} (kernel CAN support: modprobe vcan) and not inside a private network namespace "
        f"({PRIVATE_NETNS_ENV} unset; interfaces: {names}); run under 'unshare --net' / 'unshare -rn'"
    )
