"""``rhex-servo up``: the process graph as separate OS processes, in four small modules.

* :mod:`runtime.launch.table` — the process table, declared once: which processes a run has, in which order
  they start and stop, which of them sit on the CAN bus;
* :mod:`runtime.launch.plan` — everything decided before the first process starts (configuration, CAN bus,
  ports, each child's argv), pure and validated;
* :mod:`runtime.launch.children` — a started child (its log, its pidfd, parent-death signal) and the group
  process that runs the bus pair inside a private network namespace;
* :mod:`runtime.launch.events` — one selector over the children's pidfds, signals and zenoh callbacks: the
  supervision loop sleeps until something happens or a deadline is due, never polls;
* :mod:`runtime.launch.outcome` — the verdict of a run from ``sim/truth`` and ``control/state`` (the twin uses
  the same tracker);
* :mod:`runtime.launcher` — the supervision loop and ``main``.
"""
