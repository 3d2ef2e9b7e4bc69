"""Fixtures shared by the test modules."""
import pytest

from smoothturn import cli


@pytest.fixture
def eval_cli(monkeypatch):
    """``cli.main`` with only the eval subcommands registered (other subcommands' imports are not under test)."""
    monkeypatch.setattr(cli, "SUBCOMMAND_MODULES", ("smoothturn.eval.cli",))
    return cli.main
