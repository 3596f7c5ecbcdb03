"""Session setup: run the whole pytest session inside a private network namespace when CAN needs one.

The kernel here has no vcan, so the cross-process CAN tests use python-can's udp_multicast interface, which
may only run in a namespace whose sole interface is lo, so that no multicast ever reaches a real interface
(``runtime/netns.py``, docs/can.md "Tests"). In ``pytest_configure``,
unless vcan0 exists or we are already inside our namespace, the run re-execs itself as

    unshare --net|-rn sh -c '<lo prelude> && exec "$@"' _ python -m pytest <the same arguments>

with ``RHEX_PRIVATE_NETNS=1``; exec keeps the PID, the arguments, the working directory and the exit code.
If that is impossible (no unshare, user namespaces disabled, pytest started programmatically, or
``RHEX_NO_NETNS_REEXEC=1``), the run continues here and the CAN fixtures skip with the reason.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

_ROOT = Path(__file__).resolve().parent.parent
if str(_ROOT) not in sys.path:
    sys.path.insert(0, str(_ROOT))  # so that `tests.fixtures` imports whatever the rootdir import mode is

from runtime import netns  # noqa: E402

pytest_plugins = ["tests.fixtures.can_bus"]

NO_REEXEC_ENV = "RHEX_NO_NETNS_REEXEC"
NETNS_NOTE = pytest.StashKey[str]()


def _reexec_blocker(config: pytest.Config) -> str | None:
    """None if the session should re-exec into a private namespace, else why it stays here."""
    if netns.in_private_netns():
        return "already inside a private network namespace"
    if netns.vcan_available():
        return f"{netns.VCAN_NAME} is present"
    if os.environ.get(netns.PRIVATE_NETNS_ENV) == "1":
        return f"{netns.PRIVATE_NETNS_ENV}=1 is set but this namespace has more than lo (not re-executing twice)"
    if os.environ.get(NO_REEXEC_ENV) == "1":
        return f"{NO_REEXEC_ENV}=1 is set"
    if list(config.invocation_params.args) != sys.argv[1:]:
        return "pytest was started programmatically (pytest.main), so the process cannot be re-executed"
    support = netns.probe_private_netns()
    if not support.available:
        return support.reason
    return None


def pytest_configure(config: pytest.Config) -> None:
    blocker = _reexec_blocker(config)
    if blocker is None:
        argv = netns.private_netns_argv([sys.executable, "-m", "pytest", *config.invocation_params.args])
        capman = config.pluginmanager.getplugin("capturemanager")
        if capman is not None:
            capman.stop_global_capturing()  # give the new image the real stdout/stderr, not capture files
        print(
            f"rhex-servo tests: re-running inside a private network namespace ({argv[0]} {argv[1]})",
            file=sys.stderr,
            flush=True,
        )
        sys.stdout.flush()
        os.execvpe(argv[0], argv, netns.private_netns_env())
    config.stash[NETNS_NOTE] = blocker


def pytest_report_header(config: pytest.Config) -> str:
    note = config.stash.get(NETNS_NOTE, "")
    return f"CAN test bus: {note}"
