"""The firmware core's own checks: its unit tests under the sanitizers, its speed loop over the
real protocol, and the board layer's documentation against its pin map.

The protocol tests that run against both microcontrollers are in tests/test_mcu_link.py.
"""

from __future__ import annotations

import re
import subprocess
import time

import pytest
from helpers import wait_until
from mcu_rig import FIRMWARE, firmware_binary

pytest.importorskip("serial")

from hal.kobot.mcu import McuLink, McuLinkConfig
from hal.kobot.odometry import count_delta

MM_PER_TICK = 2 * 3.14159265 * 19.0 / 1440


def test_the_core_unit_tests_pass_under_address_and_undefined_behaviour_sanitizers() -> None:
    build = firmware_binary().parent
    cache = (build / "CMakeCache.txt").read_text()
    assert "KOBOT_SANITIZE:BOOL=ON" in cache
    symbols = subprocess.run(["nm", str(build / "core_tests")], capture_output=True, text=True).stdout
    assert "__asan_init" in symbols and "__ubsan_handle" in symbols  # really instrumented
    run = subprocess.run([str(build / "core_tests")], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stdout + run.stderr  # ASan/UBSan reports abort the run
    assert re.search(r"^(\d+) tests, 0 failed$", run.stdout, re.MULTILINE), run.stdout
    assert int(re.search(r"^(\d+) tests", run.stdout, re.MULTILINE).group(1)) >= 15


def test_the_speed_loop_turns_the_wheels_at_the_commanded_speed() -> None:
    """Commanded mm/s in, encoder counts out: the core's PI loop against the simulated motors."""
    from sim_hal.hil.firmware import FirmwareMcu

    mcu = FirmwareMcu(external_encoders=False, binary=firmware_binary())
    with mcu, McuLink(McuLinkConfig(port=mcu.path)) as link:

        def drive(seconds: float) -> None:  # renewed like the runtime does, before it expires
            for _ in range(round(seconds / 0.1)):
                link.set_wheels(100, -60)
                time.sleep(0.1)

        drive(0.5)  # ramp and settle
        a = link.fresh_report().report
        drive(1.0)
        b = link.fresh_report().report
        dt = (b.mcu_time_ms - a.mcu_time_ms) / 1000.0
        left = count_delta(b.encoder_left, a.encoder_left) * MM_PER_TICK / dt
        right = count_delta(b.encoder_right, a.encoder_right) * MM_PER_TICK / dt
        assert left == pytest.approx(100, rel=0.04) and right == pytest.approx(-60, rel=0.04)
        link.set_wheels(500, 500)  # beyond the drive: clamped to the Kobot's 140 mm/s
        assert wait_until(lambda: mcu.wheels == (140, 140), 0.5)


def test_the_wiring_table_matches_the_pin_map() -> None:
    pins = dict(re.findall(r"^#define (\w+) (\w+)", (FIRMWARE / "board/kobot_uno/pins.h").read_text(), re.M))
    table = dict(re.findall(r"^\| (D\d+|A\d+) \| `(\w+)` \|", (FIRMWARE / "README.md").read_text(), re.M))
    by_signal = {signal: pin for pin, signal in table.items()}
    wired = {k: v for k, v in pins.items() if k.startswith(("ENC_", "MOTOR_", "FLOOR_", "STATUS_"))}
    wired = {k: v for k, v in wired.items() if not k.endswith("_SIGN")}
    assert wired and set(wired) == set(by_signal)
    for signal, pin in wired.items():
        assert by_signal[signal] == (pin if pin.startswith("A") else f"D{pin}"), signal
