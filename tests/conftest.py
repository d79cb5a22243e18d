"""Shared fixtures: an isolated config home for tools that write there (rerun)."""

import os

import pytest
from helpers.cli import errors_say_what_to_do  # noqa: F401  (autouse: every error of a command says what to do)


@pytest.fixture(autouse=True, scope="session")
def _isolated_home(tmp_path_factory):
    home = tmp_path_factory.mktemp("xdg")
    os.environ.setdefault("XDG_CONFIG_HOME", str(home / "config"))
    os.environ.setdefault("XDG_DATA_HOME", str(home / "data"))
    yield
