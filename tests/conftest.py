"""Shared fixtures. Everything a test needs is generated here or in the test itself."""

from __future__ import annotations

import os
import sys

import pytest

# Headless everywhere: pygame teleop and matplotlib never need a display.
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture
def cli():
    """Invoke the corkit CLI in-process; returns the Typer CliRunner result."""
    from typer.testing import CliRunner

    from corkit.cli.main import app

    runner = CliRunner()

    def invoke(*args: str, **kwargs):
        return runner.invoke(app, [str(a) for a in args], **kwargs)

    return invoke


@pytest.fixture
def torch_one_thread():
    """Tiny nets run fastest on one torch thread (and far faster on a busy machine)."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(autouse=True)
def restore_torch_threads():
    """Training sets torch's thread count (`--threads`); keep that from leaking into other tests."""
    torch = sys.modules.get("torch")
    before = torch.get_num_threads() if torch is not None else None
    yield
    if before is not None:
        torch.set_num_threads(before)
