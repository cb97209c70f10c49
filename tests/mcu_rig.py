"""Both microcontrollers for the tests: the Python emulator and the compiled firmware core.

Tests that take the ``mcu_kind`` fixture (or parametrize over :data:`MCUS`) run once against
each; :func:`make_mcu` builds either with the emulator's constructor arguments.  The firmware
is built once per session into ``firmware/build/host`` (ignored by git) and the tests that need
it skip with the reason when there is no C++ compiler or CMake, unless
``KOBOT_REQUIRE_FIRMWARE=1`` (set by ``.ci/run``), which makes that a failure.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
FIRMWARE = ROOT / "firmware"
MCUS = ["emulator", "firmware"]


@functools.lru_cache(maxsize=1)
def _build() -> tuple[Path | None, str]:
    from sim_hal.hil.firmware import FirmwareUnavailable, build

    try:
        return build(FIRMWARE, FIRMWARE / "build" / "host"), ""
    except FirmwareUnavailable as exc:
        return None, str(exc)


def firmware_binary() -> Path:
    """The built ``kobot-mcu-sim`` (built on first use); skips the test when it cannot be built."""
    binary, reason = _build()
    if binary is None:
        if os.environ.get("KOBOT_REQUIRE_FIRMWARE") == "1":
            pytest.fail(f"the firmware cannot be built here: {reason}")
        pytest.skip(f"the firmware cannot be built here: {reason}")
    return binary


def make_mcu(kind: str, *args: Any, **kw: Any) -> Any:
    """An emulator or a firmware MCU, not started, from McuEmulator's arguments."""
    if kind == "firmware":
        from sim_hal.hil.firmware import FirmwareMcu

        kw.pop("watchdog", None)
        kw.setdefault("max_wheel_mm_s", 500)  # as unlimited as the emulator: the host's clamp shows
        return FirmwareMcu(*args, binary=firmware_binary(), **kw)
    from hal.kobot.mcu_emulator import McuEmulator

    return McuEmulator(*args, **kw)


def stop_time(mcu: Any, calls: list[tuple[float, int, int]]) -> float:
    """When the MCU applied its last wheel speeds (its own clock for the firmware)."""
    log = getattr(mcu, "wheel_log", None)
    return log[-1][0] if log else calls[-1][0]


def deadman_delay(mcu: Any, calls: list[tuple[float, int, int]]) -> float:
    """Seconds from the MCU applying its last non-zero WHEELS to its stop, both on the MCU's side."""
    log = list(getattr(mcu, "wheel_log", None) or calls)
    assert log and log[-1][1:] == (0, 0), log[-3:]
    return log[-1][0] - max(t for t, left, right in log[:-1] if (left, right) != (0, 0))


def longest_pass(mcu: Any) -> float:
    """The longest time between two passes of the MCU's loop so far, in seconds.

    On a host both MCUs are processes the OS schedules; a deadline can be noticed up to one pass
    late, so timing checks are bounded by this rather than by a guess at the machine's load.
    """
    if hasattr(mcu, "max_pass_s"):
        return float(mcu.max_pass_s)
    return mcu.stats()["max_pass_us"] / 1e6


@pytest.fixture(params=MCUS, name="mcu_kind")
def mcu_kind_fixture(request: pytest.FixtureRequest) -> str:
    """Each kind of MCU in turn (import ``mcu_kind_fixture`` into a test module to use it)."""
    if request.param == "firmware":
        firmware_binary()
    return request.param
