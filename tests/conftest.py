"""Fixtures shared by several test files."""

from __future__ import annotations

import os
from pathlib import Path

import pytest


@pytest.fixture
def a_file(tmp_path: Path) -> Path:
    """A regular file: nothing can be created under it, not even by root (an unwritable output)."""
    path = tmp_path / "plain-file"
    path.write_text("x")
    return path


def pytest_runtest_setup(item: pytest.Item) -> None:
    """``@pytest.mark.needs(available, reason, env)``: skip naming ``reason`` when the thing is not
    available, but fail when ``env`` is "1": .ci/run sets KOBOT_REQUIRE_KERNEL and
    KOBOT_REQUIRE_SSHD because it installs the kernel and sshd, so missing them is a CI failure."""
    for mark in item.iter_markers("needs"):
        available, reason, env = mark.args
        if not available:
            if os.environ.get(env) == "1":
                pytest.fail(f"{reason}, but {env}=1 (.ci/run provides it)", pytrace=False)
            pytest.skip(reason)
