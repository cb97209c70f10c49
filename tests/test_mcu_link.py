"""McuLink against the emulated microcontroller on a real pseudo-terminal.

Every wait is bounded; a failing condition fails its assertion after at most a few seconds.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

serial = pytest.importorskip("serial")
pytestmark = pytest.mark.robot

from helpers import wait_until  # noqa: E402

from hal.backend import BackendFault  # noqa: E402
from hal.frames import Kind  # noqa: E402
from hal.kobot.mcu import McuLink, McuLinkConfig  # noqa: E402
from hal.kobot.mcu_emulator import McuEmulator, SensorValues  # noqa: E402
from hal.kobot.protocol import (  # noqa: E402
    FLAG_WATCHDOG,
    Decoder,
    Error,
    ErrorCode,
    Heartbeat,
    Hello,
    HelloReply,
    RabReading,
    SensorReport,
    Wheels,
    encode,
)

RAB = (RabReading(Kind.ROBOT, 80), RabReading(Kind.OBSTACLE, 150), *[RabReading(Kind.NONE, 0)] * 6)


class Motors:
    """The emulator's wheel callback: records (time, left, right)."""

    def __init__(self) -> None:
        self.calls: list[tuple[float, int, int]] = []
        self._lock = threading.Lock()

    def __call__(self, left: int, right: int) -> None:
        with self._lock:
            self.calls.append((time.monotonic(), left, right))

    @property
    def last(self) -> tuple[int, int] | None:
        with self._lock:
            return self.calls[-1][1:] if self.calls else None


class Robot:
    """The emulator's sensor callback: encoders that count up, fixed floor and RAB values."""

    def __init__(self) -> None:
        self.ticks = 0

    def __call__(self) -> SensorValues:
        self.ticks += 1
        return SensorValues((10, 20, 30, 40), self.ticks, -self.ticks, RAB)


@pytest.fixture
def motors() -> Motors:
    return Motors()


@pytest.fixture
def emulator(motors: Motors, tmp_path: Path) -> Iterator[McuEmulator]:
    emu = McuEmulator(Robot(), motors, firmware_version=(2, 3, 4), link_path=str(tmp_path / "ttyKOBOT"))
    with emu:
        yield emu


def config(emu: McuEmulator, **kw: float) -> McuLinkConfig:
    return McuLinkConfig(port=emu.path, **{"silence_reconnect": 0.5, "backoff_max": 0.2, **kw})


@pytest.fixture
def link(emulator: McuEmulator) -> Iterator[McuLink]:
    with McuLink(config(emulator)) as lk:
        yield lk


def test_handshake_reports_the_firmware_version(emulator: McuEmulator) -> None:
    lk = McuLink(config(emulator))
    try:
        reply = lk.start(timeout=2.0)
        assert reply == HelloReply(1, (2, 3, 4), reply.echo_seq)
        assert lk.connected and lk.mcu == reply and lk.fault is None
        assert emulator.hellos_rx >= 1
    finally:
        lk.close()
    assert not lk.connected and lk.fault is not None


def test_sensor_reports_flow_with_host_receive_times(link: McuLink) -> None:
    first, n0 = link.fresh_report(), link.stats().frames_rx
    assert wait_until(lambda: link.stats().frames_rx >= n0 + 8, 1.0)
    latest = link.fresh_report()
    report = latest.report
    assert report.floor == (10, 20, 30, 40) and report.rab == RAB
    assert report.encoder_left == -report.encoder_right > first.report.encoder_left
    assert report.mcu_time_ms > first.report.mcu_time_ms
    assert 0 <= time.monotonic() - latest.rx_time < 0.3
    stats = link.stats()
    assert stats.crc_errors == stats.malformed == stats.frames_lost == 0


def test_wheel_commands_arrive_clamped_and_are_acknowledged(link: McuLink, motors: Motors) -> None:
    link.set_wheels(120.4, -80.6)
    assert wait_until(lambda: motors.last == (120, -81), 0.2)
    link.set_wheels(10_000, -10_000)
    assert wait_until(lambda: motors.last == (500, -500), 0.2)
    acked = link.fresh_report().report.cmd_seq
    assert wait_until(lambda: link.fresh_report().report.cmd_seq != acked, 0.3)


def test_keepalive_feeds_the_watchdog_beyond_300_ms(
    link: McuLink, emulator: McuEmulator, motors: Motors
) -> None:
    link.set_wheels(100, 100)
    assert wait_until(lambda: motors.last == (100, 100), 0.2)
    time.sleep(0.7)  # more than twice the MCU's watchdog without a new target from the runtime
    assert emulator.watchdog_trips == 0 and motors.last == (100, 100)
    assert link.fresh_report().report.flags & FLAG_WATCHDOG == 0


def test_a_target_the_runtime_stops_renewing_expires_to_zero(emulator: McuEmulator, motors: Motors) -> None:
    with McuLink(config(emulator, command_max_age=0.3)) as lk:
        lk.set_wheels(90, 90)
        assert wait_until(lambda: motors.last == (90, 90), 0.2)
        t0 = time.monotonic()
        assert wait_until(lambda: motors.last == (0, 0), 1.0)
        assert 0.25 < time.monotonic() - t0 < 0.6
        assert emulator.watchdog_trips == 0


def test_close_stops_the_motors_before_releasing_the_port(emulator: McuEmulator, motors: Motors) -> None:
    lk = McuLink(config(emulator))
    lk.start()
    lk.set_wheels(70, 70)
    assert wait_until(lambda: motors.last == (70, 70), 0.2)
    lk.close()
    assert wait_until(lambda: motors.last == (0, 0), 0.1)
    assert emulator.watchdog_trips == 0


class RawHost:
    """A host that speaks the protocol by hand, to watch the emulator's watchdog."""

    def __init__(self, path: str) -> None:
        self.port = serial.Serial(path, 115200, timeout=0.01)
        self.decoder = Decoder()
        self.seq = 0
        self.received: list[object] = []

    def send(self, msg: object) -> None:
        self.port.write(encode(msg, self.seq))  # type: ignore[arg-type]
        self.seq += 1

    def pump(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.received += [f.msg for f in self.decoder.feed(self.port.read(4096))]

    def reports(self) -> list[SensorReport]:
        return [m for m in self.received if isinstance(m, SensorReport)]


@pytest.fixture
def raw_host(emulator: McuEmulator) -> Iterator[RawHost]:
    host = RawHost(emulator.path)
    yield host
    host.port.close()


def test_emulator_watchdog_stops_the_motors_300_ms_after_the_last_command(
    raw_host: RawHost, emulator: McuEmulator, motors: Motors
) -> None:
    raw_host.send(Hello())
    raw_host.send(Wheels(100, 100))
    t_cmd = time.monotonic()
    assert wait_until(lambda: motors.last == (100, 100), 0.2)
    for _ in range(6):  # heartbeats keep the motors running
        raw_host.pump(0.05)
        raw_host.send(Heartbeat())
    assert motors.last == (100, 100) and emulator.watchdog_trips == 0
    t_last = time.monotonic()
    raw_host.pump(0.6)  # the host goes quiet
    assert motors.last == (0, 0) and emulator.watchdog_trips == 1
    stop_time = motors.calls[-1][0]
    assert 0.29 < stop_time - t_last < 0.4 and stop_time - t_cmd > 0.5
    assert Error(ErrorCode.WATCHDOG, "no command for 300 ms: motors stopped") in raw_host.received
    assert raw_host.reports()[-1].flags & FLAG_WATCHDOG
    raw_host.send(Heartbeat())  # a heartbeat neither restarts the motors nor clears the flag
    raw_host.pump(0.1)
    assert motors.last == (0, 0) and raw_host.reports()[-1].flags & FLAG_WATCHDOG
    raw_host.send(Wheels(50, 50))  # a new WHEELS does both
    raw_host.pump(0.1)
    assert motors.last == (50, 50) and not raw_host.reports()[-1].flags & FLAG_WATCHDOG


def test_emulator_streams_only_after_hello(raw_host: RawHost) -> None:
    raw_host.pump(0.1)
    assert raw_host.reports() == []
    raw_host.send(Hello())
    raw_host.pump(0.15)
    assert isinstance(raw_host.received[0], HelloReply) and len(raw_host.reports()) >= 4


def test_silent_mcu_is_a_fault_within_max_age_and_the_motors_are_stopped(
    link: McuLink, emulator: McuEmulator, motors: Motors
) -> None:
    link.set_wheels(100, 100)
    assert wait_until(lambda: motors.last == (100, 100), 0.2)
    emulator.silent = True
    t0 = time.monotonic()
    assert wait_until(lambda: link.fault is not None, 1.0)
    assert time.monotonic() - t0 < link.config.max_age + 0.05
    with pytest.raises(BackendFault, match="old"):
        link.fresh_report()
    assert wait_until(lambda: motors.last == (0, 0), 0.2)  # the link commands zero itself
    assert emulator.watchdog_trips == 0  # ... and keeps the MCU's watchdog fed meanwhile
    emulator.silent = False  # after the MCU recovers the link heals, the old target is not resumed
    assert wait_until(lambda: link.fault is None, 3.0)
    time.sleep(0.15)
    assert motors.last == (0, 0)


def test_garbage_and_crc_errors_are_counted_and_the_link_resyncs(
    link: McuLink, emulator: McuEmulator
) -> None:
    emulator.inject(b"\x00line noise \xff\xfe\x13\x00")
    for _ in range(3):
        emulator.inject_corrupt()
    emulator.inject(b"\x05\x01\x02")  # no delimiter: swallows the next frame, then resyncs
    assert wait_until(lambda: link.stats().crc_errors == 3 and link.stats().malformed >= 2, 1.0)
    before = link.stats().frames_rx
    assert wait_until(lambda: link.stats().frames_rx >= before + 5, 1.0)
    assert link.fault is None and link.connected


def test_mcu_errors_are_recorded(link: McuLink, emulator: McuEmulator) -> None:
    emulator.send(Error(ErrorCode.MOTOR_FAULT, "left stall"))
    assert wait_until(lambda: link.last_error is not None, 0.5)
    assert link.last_error == Error(ErrorCode.MOTOR_FAULT, "left stall")
    assert link.stats().mcu_errors == 1 and link.fault is None


def test_unplug_is_a_fault_and_replug_reconnects(
    link: McuLink, emulator: McuEmulator, motors: Motors
) -> None:
    link.set_wheels(100, 100)
    assert wait_until(lambda: motors.last == (100, 100), 0.2)
    emulator.unplug()
    assert wait_until(lambda: not link.connected and link.fault is not None, 0.5)
    with pytest.raises(BackendFault):
        link.fresh_report()
    assert wait_until(lambda: motors.last == (0, 0), 0.5)  # the MCU's own watchdog
    time.sleep(0.3)  # a few failed reopen attempts while the device is gone
    emulator.plug()
    assert wait_until(lambda: link.fault is None, 3.0)
    stats = link.stats()
    assert (stats.reconnects, stats.disconnects) == (1, 1)
    time.sleep(0.15)
    assert motors.last == (0, 0)  # the target from before the unplug was forgotten


def test_a_short_outage_also_forgets_the_target(emulator: McuEmulator, motors: Motors) -> None:
    with McuLink(config(emulator, max_age=1.0)) as lk:  # the data never goes stale here
        lk.set_wheels(100, 100)
        assert wait_until(lambda: motors.last == (100, 100), 0.2)
        emulator.unplug()
        emulator.plug()
        assert wait_until(lambda: lk.stats().reconnects == 1 and lk.fault is None, 2.0)
        assert wait_until(lambda: motors.last == (0, 0), 0.3)
        time.sleep(0.15)
        assert motors.last == (0, 0)


def test_protocol_mismatch_fails_the_start(tmp_path: Path) -> None:
    with McuEmulator(protocol_version=2) as emu:
        lk = McuLink(McuLinkConfig(port=emu.path))
        t0 = time.monotonic()
        with pytest.raises(BackendFault, match="v2"):
            lk.start(timeout=2.0)
        assert time.monotonic() - t0 < 1.0
        assert not lk.connected


def test_missing_port_fails_the_start(tmp_path: Path) -> None:
    lk = McuLink(McuLinkConfig(port=str(tmp_path / "nothing-here")))
    with pytest.raises(BackendFault, match="nothing-here"):
        lk.start(timeout=0.3)
    lk.stop_motors()  # still safe after a failed start
