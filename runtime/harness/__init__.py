"""Harnesses that run the process graph as separate OS processes and watch it from outside: child processes
with their own ``NOTIFY_SOCKET`` (:mod:`runtime.harness.children`), a CAN sniffer
(:mod:`runtime.harness.can_sniffer`) and the simulated graph with fault injection
(:mod:`runtime.harness.graph`). The safety bench and the process-level tests both use them; every wait in
them is bounded and fails with :class:`~runtime.harness.children.HarnessError`."""
