"""Fixtures shared by several test files."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture
def a_file(tmp_path: Path) -> Path:
    """A regular file: nothing can be created under it, not even by root (an unwritable output)."""
    path = tmp_path / "plain-file"
    path.write_text("x")
    return path
