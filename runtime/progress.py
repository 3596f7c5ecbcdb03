"""Progress of long work on stderr, with rate and ETA (tqdm), or nothing with ``--quiet``.

One implementation for every long command — ``campaign``, ``table1``, ``bench`` — so each shows the same
bar and takes the same ``--quiet``. A :class:`Progress` is the ``progress(done, total)`` callback the campaign
runners take (``runtime.executors.ordered_map``); stdout stays the command's result only.
"""

from __future__ import annotations

import argparse
import sys
from types import TracebackType
from typing import Never

from tqdm import tqdm


def add_quiet_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quiet", action="store_true", help="no progress bar on stderr (for scripts and logs)")


class Progress:
    """``progress(done, total)`` → a tqdm bar named ``label`` counting ``unit``; silent when ``quiet``."""

    def __init__(self, label: str, unit: str = "run", quiet: bool = False) -> None:
        self.label = label
        self.unit = unit
        self.quiet = quiet
        self._bar: tqdm[Never] | None = None  # a bar without an iterable

    def __call__(self, done: int, total: int) -> None:
        if self.quiet:
            return
        if self._bar is None:
            self._bar = tqdm(total=total, desc=self.label, unit=self.unit, file=sys.stderr, mininterval=0.5,
                             dynamic_ncols=True)  # fmt: skip
        self._bar.update(done - self._bar.n)
        if done >= total:
            self.close()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self) -> Progress:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
