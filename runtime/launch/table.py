"""The process table of a run: every process ``rhex-servo up`` (and the test harness) starts, declared once.

Order of the table = start order. ``stop_rank`` orders the stop: the supervisor first (nothing new is
commanded), the driver before the simulated motor stack (its STOP (SHUTDOWN) still has a listener), the
router last (everyone can still say goodbye).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

Role = Literal["always", "sim", "robot", "telemetry"]
"""``sim``: only with ``--sim``; ``robot``: only without; ``telemetry``: only when recording or serving a viewer."""


@dataclass(frozen=True)
class ProcessEntry:
    """One process of the graph: its liveliness name, its ``rhex-servo`` subcommand and its place in a run."""

    name: str
    command: str
    role: Role
    stop_rank: int
    on_bus: bool = False
    """It talks CAN: runs inside the bus namespace when the launcher makes one."""
    sim_args: tuple[str, ...] = ()
    """Extra arguments with ``--sim``."""
    args: tuple[str, ...] = ()
    """Extra arguments always."""


PROCESS_TABLE: tuple[ProcessEntry, ...] = (
    ProcessEntry("router", "router", "always", stop_rank=9),
    ProcessEntry("sim_robot", "sim-robot", "sim", stop_rank=3, on_bus=True),
    ProcessEntry("capture", "capture", "always", stop_rank=4, sim_args=("--source", "sim")),
    ProcessEntry("driver", "driver", "always", stop_rank=2, on_bus=True),
    ProcessEntry("vision", "vision", "always", stop_rank=5),
    ProcessEntry("pose", "pose", "always", stop_rank=6),
    ProcessEntry("supervisor", "supervisor", "always", stop_rank=0, args=("--idle",)),
    ProcessEntry("telemetry", "telemetry", "telemetry", stop_rank=7),
)

BUS_GROUP = "bus-group"
"""The name of the group process that holds the ``on_bus`` processes inside a private network namespace."""
BUS_GROUP_STOP_RANK = 1

ENTRIES = {e.name: e for e in PROCESS_TABLE}


def entries(sim: bool, telemetry: bool) -> tuple[ProcessEntry, ...]:
    """The processes of a run, in start order."""
    wanted: set[Role] = {"always", "sim" if sim else "robot"}
    if telemetry:
        wanted.add("telemetry")
    return tuple(e for e in PROCESS_TABLE if e.role in wanted)


def stop_rank(name: str) -> int:
    """Where ``name`` stops (lower: earlier); unknown names after every known one."""
    if name == BUS_GROUP:
        return BUS_GROUP_STOP_RANK
    entry = ENTRIES.get(name)
    return entry.stop_rank if entry else len(PROCESS_TABLE) + 1


def stop_order(names: list[str]) -> list[str]:
    """``names`` sorted for stopping (a stable sort: unknown names last, in their given order)."""
    return sorted(names, key=stop_rank)
