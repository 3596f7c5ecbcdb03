"""Every ``rhex-servo`` subcommand prints its help (a broken parser is found here, not by a user)."""

from __future__ import annotations

import contextlib
import io

import pytest

from runtime.cli import COMMANDS, main


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_subcommand_prints_its_help(command: str) -> None:
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit) as done:
        main([command, "--help"])
    assert done.value.code == 0
    assert f"rhex-servo {command}" in out.getvalue()
