"""CPU scheduling of one process: the GIL switch interval, a real-time policy, a PM QoS CPU latency request.

On a 2-core robot computer the control path (camera → vision → pose → supervisor → driver, and the router
that carries their messages) shares the CPU with telemetry, logging and, in simulation, the renderer and the
robot twin. Under the default scheduler a frame that arrives while another process holds the core waits a
time slice, which is what puts the tail of the frame → CAN latency at tens of milliseconds. Three levers:

* ``sys.setswitchinterval``: a zenoh callback thread waiting for the GIL behind a busy Python thread waits up
  to the switch interval (5 ms by default; measured: 3.2 ms median, 9.4 ms p99 for a 64 B message, 1.1 / 1.6
  ms at 1 ms). Applied in every process.
* ``SCHED_FIFO`` at ``[runtime] realtime_priority`` for the processes named in ``[runtime] realtime_processes``:
  they then preempt everything at normal priority as soon as a message wakes them. Applied before the zenoh
  session opens, so zenoh's runtime threads (created later) inherit it. Needs CAP_SYS_NICE or an RLIMIT_RTPRIO
  at least the priority (systemd: ``LimitRTPRIO=``); without either the process logs a warning (its
  "session open" log line says what it got) and runs at normal priority — a robot must not refuse to start
  over latency. The kernel's real-time throttling (``kernel.sched_rt_runtime_us``, 95 % by default) keeps a
  runaway real-time process from locking the machine; every one of these processes blocks on its input, so
  none spins.
* A PM QoS request, ``[runtime] cpu_dma_latency_us`` ≥ 0, held open on ``/dev/cpu_dma_latency`` by the
  router (the request is system-wide; one holder serves the whole stack) for its lifetime: the kernel then
  keeps idle CPUs out of idle states slower to leave than that. Every hop of the graph wakes a process from
  idle, and in this 2-vCPU VM waking a halted vCPU was a large share of each hop (frame → CAN p99
  10.3 → 8.6 ms with 0 µs). Needs write access to the device (root, or a udev rule); without it the router
  logs the problem and runs on. Costs power: idle CPUs poll instead of sleeping.
"""

from __future__ import annotations

import os
import struct
import sys
from dataclasses import dataclass

MAX_PRIORITY = 99
CPU_DMA_LATENCY = "/dev/cpu_dma_latency"


@dataclass(frozen=True)
class SchedulingResult:
    """What was applied: the policy name, its priority (0 for normal), the switch interval, and any problem."""

    policy: str
    priority: int
    switch_interval_s: float
    problem: str | None = None

    def describe(self) -> str:
        where = f"{self.policy}" + (f" {self.priority}" if self.priority else "")
        return where + (f" (wanted real-time: {self.problem})" if self.problem else "")


def wanted_priority(process: str, priority: int, processes: tuple[str, ...]) -> int:
    """The real-time priority this process should run at: ``priority`` if it is listed, else 0 (normal)."""
    if not 0 <= priority <= MAX_PRIORITY:
        raise ValueError(f"realtime priority must be in 0..{MAX_PRIORITY}, got {priority}")
    return priority if priority > 0 and process in processes else 0


def apply(process: str, *, switch_interval_s: float, priority: int, processes: tuple[str, ...]) -> SchedulingResult:
    """Set the switch interval and, if this process is listed with a priority > 0, SCHED_FIFO for its thread.

    Threads started afterwards inherit the policy; call this before opening the zenoh session.
    """
    sys.setswitchinterval(switch_interval_s)
    want = wanted_priority(process, priority, processes)
    if want == 0:
        return SchedulingResult("normal", 0, switch_interval_s)
    if not hasattr(os, "sched_setscheduler"):
        return SchedulingResult("normal", 0, switch_interval_s, "this platform has no sched_setscheduler")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(want))
    except PermissionError:
        return SchedulingResult(
            "normal",
            0,
            switch_interval_s,
            f"SCHED_FIFO {want} not permitted (needs CAP_SYS_NICE or RLIMIT_RTPRIO >= {want}; systemd: LimitRTPRIO=)",
        )
    except OSError as e:
        return SchedulingResult("normal", 0, switch_interval_s, f"SCHED_FIFO {want}: {e.strerror or e}")
    return SchedulingResult("fifo", want, switch_interval_s)


class LatencyRequest:
    """A held PM QoS CPU latency request (``/dev/cpu_dma_latency``); released by :meth:`close` or at exit."""

    def __init__(self, fd: int | None, microseconds: int, problem: str | None) -> None:
        self.fd = fd
        self.microseconds = microseconds
        self.problem = problem

    def describe(self) -> str:
        if self.fd is not None:
            return f"cpu_dma_latency {self.microseconds} us"
        return f"cpu_dma_latency not held: {self.problem}" if self.problem else "cpu_dma_latency off"

    def close(self) -> None:
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None


LATENCY_HOLDER = "router"


def hold_cpu_latency(
    process: str, microseconds: int, device: str = CPU_DMA_LATENCY, holder: str = LATENCY_HOLDER
) -> LatencyRequest:
    """Ask the kernel for at most ``microseconds`` of CPU wake-up latency while the request is held.

    Only in the ``holder`` process and for ``microseconds`` ≥ 0; the request lasts as long as the file stays
    open (the kernel's PM QoS interface), so it ends with the process however that ends.
    """
    if microseconds < 0 or process != holder:
        return LatencyRequest(None, microseconds, None)
    try:
        fd = os.open(device, os.O_WRONLY | os.O_CLOEXEC)
    except OSError as e:
        return LatencyRequest(None, microseconds, f"{device}: {e.strerror or e}")
    try:
        os.write(fd, struct.pack("=i", microseconds))
    except OSError as e:
        os.close(fd)
        return LatencyRequest(None, microseconds, f"{device}: {e.strerror or e}")
    return LatencyRequest(fd, microseconds, None)
