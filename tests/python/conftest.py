"""Shared fixtures: the shared data folder and the photoform binary."""

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def data_dir() -> Path:
    """`PHOTOFORM_DATA`, default `../shared/data` beside the project.

    Missing data fails the test when `CI` is set and skips it otherwise.
    """
    d = Path(os.environ.get("PHOTOFORM_DATA", ROOT.parent / "shared" / "data"))
    if (d / "README.md").is_file():
        return d
    if os.environ.get("CI"):
        pytest.fail(f"CI is set but the shared data folder {d} is missing")
    pytest.skip(f"shared data folder {d} not found")


@pytest.fixture
def data() -> Path:
    return data_dir()


@pytest.fixture
def cli() -> Path:
    exe = Path(os.environ.get("PHOTOFORM_BIN", ROOT / "target" / "release" / "photoform"))
    if not exe.is_file():
        pytest.fail(f"photoform binary {exe} not found; build it with cargo build --release")
    return exe
