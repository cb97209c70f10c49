"""McuLink against both microcontrollers on a real pseudo-terminal.

Every test that takes ``mcu_kind`` runs against the Python emulator and against the compiled
firmware core (``firmware/``, its host build on a pty): the same host code, the same
assertions.  Every wait is bounded; a failing condition fails its assertion after at most a
few seconds.
"""

from __future__ import annotations

import itertools
import logging
import os
import random
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

serial = pytest.importorskip("serial")
pytestmark = pytest.mark.robot

from helpers import STALL_S, Lateness, wait_until  # noqa: E402
from mcu_rig import (  # noqa: E402, F401
    deadman_delay,
    longest_pass,
    make_mcu,
    mcu_kind_fixture,
    stop_time,
)

from hal.backend import BackendFault  # noqa: E402
from hal.frames import Kind  # noqa: E402
from hal.kobot.mcu import McuLink, McuLinkConfig  # noqa: E402
from hal.kobot.mcu_emulator import SensorValues  # noqa: E402
from hal.kobot.protocol import (  # noqa: E402
    FLAG_CMD_VALID,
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
def emulator(mcu_kind: str, motors: Motors, tmp_path: Path) -> Iterator[Any]:
    """The microcontroller under test (either kind; named for the tests written first)."""
    mcu = make_mcu(
        mcu_kind, Robot(), motors, firmware_version=(2, 3, 4), link_path=str(tmp_path / "ttyKOBOT")
    )
    with mcu:
        yield mcu


def config(emu: Any, **kw: float) -> McuLinkConfig:
    return McuLinkConfig(port=emu.path, **{"silence_reconnect": 0.5, "backoff_max": 0.2, **kw})


@pytest.fixture
def link(emulator: Any) -> Iterator[McuLink]:
    with McuLink(config(emulator)) as lk:
        yield lk


def test_handshake_reports_the_firmware_version(emulator: Any) -> None:
    lk = McuLink(config(emulator))
    try:
        reply = lk.start(timeout=2.0)
        assert reply == HelloReply(1, (2, 3, 4), reply.echo_seq)
        assert lk.connected and lk.mcu == reply and lk.fault is None
        assert wait_until(lambda: emulator.hellos_rx >= 1, 0.5)  # the firmware reports it as an event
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
    assert link.fresh_report().report.flags & FLAG_CMD_VALID


def test_keepalive_feeds_the_watchdog_beyond_300_ms(link: McuLink, emulator: Any, motors: Motors) -> None:
    link.set_wheels(100, 100)
    assert wait_until(lambda: motors.last == (100, 100), 0.2)
    time.sleep(0.7)  # more than twice the MCU's watchdog without a new target from the runtime
    assert emulator.watchdog_trips == 0 and motors.last == (100, 100)
    assert link.fresh_report().report.flags & FLAG_WATCHDOG == 0


def test_a_target_the_runtime_stops_renewing_expires_to_zero(emulator: Any, motors: Motors) -> None:
    with McuLink(config(emulator, command_max_age=0.3)) as lk:
        lk.set_wheels(90, 90)
        assert wait_until(lambda: motors.last == (90, 90), 0.2)
        t0 = time.monotonic()
        assert wait_until(lambda: motors.last == (0, 0), 1.0)
        assert 0.25 < time.monotonic() - t0 < 0.6
        assert emulator.watchdog_trips == 0


def test_close_stops_the_motors_before_releasing_the_port(emulator: Any, motors: Motors) -> None:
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

    def pump_until(self, done: Callable[[], bool], timeout: float) -> bool:
        """Read until ``done()`` or ``timeout`` seconds have passed; whether it is done."""
        deadline = time.monotonic() + timeout
        while not done() and time.monotonic() < deadline:
            self.pump(0.01)
        return done()

    def reports(self) -> list[SensorReport]:
        return [m for m in self.received if isinstance(m, SensorReport)]

    def rejected(self) -> int:
        """Frames the decoder has thrown away so far (bad CRC, malformed, unsupported, bad length)."""
        d = self.decoder
        return d.crc_errors + d.malformed + d.unsupported + d.bad_length


@pytest.fixture
def raw_host(emulator: Any) -> Iterator[RawHost]:
    host = RawHost(emulator.path)
    yield host
    host.port.close()


def test_the_deadman_stops_the_motors_300_ms_after_the_last_command(
    raw_host: RawHost, emulator: Any, motors: Motors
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
    stop = stop_time(emulator, motors.calls)
    assert 0.29 < stop - t_last < 0.4 and stop - t_cmd > 0.5
    assert Error(ErrorCode.WATCHDOG, "no command for 300 ms: motors stopped") in raw_host.received
    assert raw_host.reports()[-1].flags & FLAG_WATCHDOG
    raw_host.send(Heartbeat())  # a heartbeat neither restarts the motors nor clears the flag
    raw_host.pump(0.1)
    assert motors.last == (0, 0) and raw_host.reports()[-1].flags & FLAG_WATCHDOG
    raw_host.send(Wheels(50, 50))  # a new WHEELS does both
    raw_host.pump(0.1)
    assert motors.last == (50, 50) and not raw_host.reports()[-1].flags & FLAG_WATCHDOG


def test_wheels_at_zero_within_300_ms_and_one_report_of_the_last_wheels_frame(
    raw_host: RawHost, emulator: Any, motors: Motors
) -> None:
    raw_host.send(Hello())
    raw_host.pump(0.05)
    raw_host.send(Wheels(120, 120))
    t_last = time.monotonic()  # the last WHEELS frame: the host sends nothing more
    deadline = t_last + 1.0
    flagged = None
    with Lateness() as late:
        while flagged is None and time.monotonic() < deadline:
            for f in raw_host.decoder.feed(raw_host.port.read(4096)):
                if isinstance(f.msg, SensorReport) and f.msg.flags & FLAG_WATCHDOG:
                    flagged = time.monotonic()  # the host sees the stop
    assert flagged is not None and motors.last == (0, 0) and emulator.watchdog_trips == 1
    # Each bound is the sum of designed and measured delays, not a guess at the machine's load:
    # the MCU stops the motors at its loop's first pass after 300 ms (+2 ms: the firmware core
    # counts whole ms), its next report says so, and the host's read (10 ms timeout) returns it,
    # as late as this process's threads ran.
    gap = longest_pass(emulator)
    assert gap < STALL_S and late.worst < STALL_S
    at_mcu = 0.3 + gap + 0.002
    assert 0.299 <= deadman_delay(emulator, motors.calls) < at_mcu  # the motors, at the MCU
    at_host = at_mcu + emulator.report_period + gap + raw_host.port.timeout + late.worst
    assert flagged - t_last < at_host  # ... and the report saying so, at the host


def test_a_stopped_robot_does_not_trip_the_deadman(raw_host: RawHost, emulator: Any, motors: Motors) -> None:
    raw_host.send(Hello())
    raw_host.send(Wheels(80, 80))
    raw_host.send(Wheels(0, 0))  # a host's last words before it exits
    raw_host.pump(0.6)
    assert motors.last == (0, 0) and emulator.watchdog_trips == 0
    assert Error(ErrorCode.WATCHDOG, "no command for 300 ms: motors stopped") not in raw_host.received
    assert not raw_host.reports()[-1].flags & FLAG_WATCHDOG


def test_heartbeats_until_the_first_hello_then_reports(raw_host: RawHost, motors: Motors) -> None:
    raw_host.send(Wheels(100, 100))  # before any HELLO: ignored
    raw_host.pump(0.5)
    assert raw_host.reports() == [] and motors.last in (None, (0, 0))
    assert 1 <= sum(isinstance(m, Heartbeat) for m in raw_host.received) <= 4  # every 200 ms
    raw_host.received.clear()
    raw_host.send(Hello())
    raw_host.pump(0.3)
    assert isinstance(raw_host.received[0], HelloReply) and len(raw_host.reports()) >= 8
    assert not any(isinstance(m, Heartbeat) for m in raw_host.received)


def test_a_hello_in_another_version_is_answered_in_v1_and_starts_nothing(raw_host: RawHost) -> None:
    raw_host.port.write(encode(Hello(2, (9, 0, 0)), 5, version=2))
    raw_host.pump(0.3)
    replies = [m for m in raw_host.received if isinstance(m, HelloReply)]
    assert replies == [HelloReply(1, (2, 3, 4), 5)] and raw_host.reports() == []


def test_garbage_from_the_host_is_survived_and_reported_once_a_second(
    raw_host: RawHost, emulator: Any, motors: Motors
) -> None:
    rng = random.Random(7)
    raw_host.send(Hello())
    for _ in range(20):  # 20 kB of noise in bursts, with the deadman's commands in between
        raw_host.port.write(bytes(rng.randrange(256) for _ in range(1000)))
        raw_host.send(Wheels(60, 60))
        raw_host.pump(0.03)
    raw_host.pump(1.2)
    errors = [m for m in raw_host.received if isinstance(m, Error) and m.code == ErrorCode.BAD_FRAME]
    assert 1 <= len(errors) <= 3 and all(e.text.endswith("rejected") for e in errors)
    raw_host.received.clear()
    raw_host.send(Wheels(70, -70))  # and it still works
    raw_host.pump(0.1)
    assert motors.last == (70, -70) and raw_host.reports()


def test_the_mcu_never_waits_for_a_host_that_does_not_read(mcu_kind: str, motors: Motors) -> None:
    with make_mcu(mcu_kind, Robot(), motors, report_period=0.002) as mcu:  # 27 kB/s of reports
        host = RawHost(mcu.path)
        try:
            host.send(Hello())
            host.send(Wheels(100, 100))

            def dropped() -> int:
                return mcu.stats()["tx_dropped"] if mcu_kind == "firmware" else mcu.tx_dropped

            # the host reads nothing: the pty's 20 kB buffer fills (within a second here, later
            # on a slower CPU: the MCU's own pace, not a fixed time) and what does not fit is
            # dropped, not waited for
            assert wait_until(lambda: dropped() > 100, 60.0, every=0.05)
            assert motors.last == (0, 0) and mcu.watchdog_trips == 1
            # The loop never waited for the host (a blocking write would stall it until the host
            # reads, 1.7 s on, far over STALL_S); and the deadman stopped the motors at the loop's
            # first pass after the 300 ms, on time all the same (+2 ms: the firmware core's clock
            # counts whole ms). The bound is the loop's own longest pass, not a guess at the load.
            gap = longest_pass(mcu)
            assert gap < STALL_S
            assert 0.299 <= deadman_delay(mcu, motors.calls) < 0.3 + gap + 0.002
            host.pump(0.3)  # the host reads again: whole frames, from the next one on
            # ... once it has read the backlog (20 kB take more than 0.3 s on a slow CPU) and one
            # report more: the frame cut where the buffer was full is rejected only when the
            # delimiter of the whole frame after it arrives
            assert host.pump_until(lambda: host.port.in_waiting == 0, 60.0)
            after = len(host.reports())
            assert host.pump_until(lambda: len(host.reports()) > after, 60.0)
            host.received.clear()
            rejected = host.rejected()
            assert host.pump_until(lambda: len(host.reports()) > 20, 2.0)
            assert host.rejected() == rejected
        finally:
            host.port.close()


def test_silent_mcu_is_a_fault_within_max_age_and_the_motors_are_stopped(
    link: McuLink, emulator: Any, motors: Motors
) -> None:
    link.set_wheels(100, 100)
    assert wait_until(lambda: motors.last == (100, 100), 0.2)
    with Lateness() as late:
        emulator.silent = True
        t0 = time.monotonic()
        assert wait_until(lambda: link.fault is not None, 1.0, every=0.001)
        took = time.monotonic() - t0
    # By design the link notices at its first pass after max_age, and it passes once a keepalive
    # period; on top of that what the machine adds, each term measured here: the MCU falls silent
    # at its next pass (its longest pass), and the link's thread and this one, which polls, each
    # wake up late by up to late.worst (CI saw 0.366 s against 0.35; arm64 emulation 0.377 s
    # against a bound with one late.worst of 0.366)
    assert late.worst < STALL_S
    gap = longest_pass(emulator)
    assert took < link.config.max_age + link.config.keepalive_period + gap + 2 * late.worst + 0.002
    with pytest.raises(BackendFault, match="old"):
        link.fresh_report()
    assert wait_until(lambda: motors.last == (0, 0), 0.2)  # the link commands zero itself
    assert emulator.watchdog_trips == 0  # ... and keeps the MCU's watchdog fed meanwhile
    emulator.silent = False  # after the MCU recovers the link heals, the old target is not resumed
    assert wait_until(lambda: link.fault is None, 3.0)
    time.sleep(0.15)
    assert motors.last == (0, 0)


def test_garbage_and_crc_errors_are_counted_and_the_link_resyncs(link: McuLink, emulator: Any) -> None:
    emulator.inject(b"\x00line noise \xff\xfe\x13\x00")
    for _ in range(3):
        emulator.inject_corrupt()
    emulator.inject(b"\x05\x01\x02")  # no delimiter: swallows the next frame, then resyncs
    assert wait_until(lambda: link.stats().crc_errors == 3 and link.stats().malformed >= 2, 1.0)
    before = link.stats().frames_rx
    assert wait_until(lambda: link.stats().frames_rx >= before + 5, 1.0)
    assert link.fault is None and link.connected


def test_mcu_errors_are_recorded(link: McuLink, emulator: Any) -> None:
    emulator.send(Error(ErrorCode.MOTOR_FAULT, "left stall"))
    assert wait_until(lambda: link.last_error is not None, 0.5)
    assert link.last_error == Error(ErrorCode.MOTOR_FAULT, "left stall")
    assert link.stats().mcu_errors == 1 and link.fault is None


def test_unplug_is_a_fault_and_replug_reconnects(link: McuLink, emulator: Any, motors: Motors) -> None:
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


def test_a_short_outage_also_forgets_the_target(emulator: Any, motors: Motors) -> None:
    with McuLink(config(emulator, max_age=1.0)) as lk:  # the data never goes stale here
        lk.set_wheels(100, 100)
        assert wait_until(lambda: motors.last == (100, 100), 0.2)
        emulator.unplug()
        emulator.plug()
        assert wait_until(lambda: lk.stats().reconnects == 1 and lk.fault is None, 2.0)
        assert wait_until(lambda: motors.last == (0, 0), 0.3)
        time.sleep(0.15)
        assert motors.last == (0, 0)


def test_protocol_mismatch_fails_the_start(mcu_kind: str) -> None:
    with make_mcu(mcu_kind, protocol_version=2) as emu:
        lk = McuLink(McuLinkConfig(port=emu.path))
        t0 = time.monotonic()
        with pytest.raises(BackendFault, match="v2"):
            lk.start(timeout=2.0)
        assert time.monotonic() - t0 < 1.0
        assert not lk.connected


def test_protocol_mismatch_is_retried_slowly_until_a_firmware_update(mcu_kind: str, tmp_path: Path) -> None:
    port = str(tmp_path / "ttyKOBOT")
    mcu = make_mcu(mcu_kind, protocol_version=2, link_path=port).start()
    lk = McuLink(McuLinkConfig(port=port, backoff_max=0.5))
    result: list[object] = []
    starter = threading.Thread(target=lambda: result.append(lk.start(timeout=1.0, mismatch_timeout=10.0)))
    try:
        starter.start()
        time.sleep(2.0)
        assert starter.is_alive() and not result and "v2" in (lk.fault or "")
        assert 3 <= mcu.hellos_rx <= 6  # one handshake per 0.5 s: slowly, not in a loop
        mcu.close()
        mcu = make_mcu(mcu_kind, link_path=port).start()  # the firmware was updated
        starter.join(timeout=3.0)
        assert isinstance(result[0], HelloReply) and result[0].protocol_version == 1
        assert wait_until(lambda: lk.fault is None, 1.0)
    finally:
        lk.close()
        starter.join(timeout=3.0)
        mcu.close()


def test_missing_port_fails_the_start(tmp_path: Path) -> None:
    lk = McuLink(McuLinkConfig(port=str(tmp_path / "nothing-here")))
    with pytest.raises(BackendFault, match="nothing-here"):
        lk.start(timeout=0.3)
    lk.stop_motors()  # still safe after a failed start


def test_two_lost_wheels_frames_never_trip_the_deadman(emulator: Any, motors: Motors) -> None:
    """docs/mcu-protocol.md §8: the host's keepalive leaves room for two lost frames in a row.

    A trip counts against the promise unless the host itself stalled just before it (sent
    nothing, not even a frame that was then lost, for more than 2.5 keepalive periods): on an
    overloaded machine the OS can leave any process unscheduled for a while, and that is not
    frame loss.  With the old 100 ms keepalive about every second episode tripped without any stall.
    """
    period = McuLinkConfig().keepalive_period
    with McuLink(config(emulator)) as lk:
        lk.set_wheels(100, 100)
        assert wait_until(lambda: motors.last == (100, 100), 0.2)
        for _ in range(24):  # 24 times, two consecutive WHEELS frames lost on the wire
            lk.set_wheels(100, 100)  # the runtime renews its target every tick
            emulator.drop_wheels(2)
            time.sleep(0.2)
    arrivals = sorted(emulator.wheels_arrivals)

    def host_stalled(trip: float) -> bool:
        sent = [t for t in arrivals if trip - 0.45 <= t <= trip] + [trip]
        return max(b - a for a, b in itertools.pairwise(sent)) > 2.5 * period

    unexplained = [t for t in emulator.trip_log if not host_stalled(t)]
    assert unexplained == []
    assert len(arrivals) >= 24 * 0.2 / period * 0.8  # the host did keep sending


def test_a_burst_of_corrupted_bytes_is_recovered_from_without_a_reconnect(
    link: McuLink, emulator: Any
) -> None:
    rng = random.Random(3)
    emulator.inject(bytes(rng.randrange(256) for _ in range(8000)))
    emulator.inject(b"\x00")
    assert wait_until(lambda: link.stats().crc_errors + link.stats().malformed > 10, 1.0)
    before = link.stats().frames_rx
    assert wait_until(lambda: link.stats().frames_rx >= before + 5, 1.0)
    assert link.fault is None and link.stats().reconnects == 0


def test_frame_faults_are_logged_at_once_then_at_most_every_fault_log_every(
    emulator: Any, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.WARNING, logger="hal.kobot.mcu")

    def logged() -> list[str]:
        return [r.getMessage() for r in caplog.records if "rejected" in r.getMessage()]

    def counts() -> list[int]:
        return [int(line.split(": ")[1].split()[0]) for line in logged()]

    every = 0.6
    with McuLink(config(emulator, fault_log_every=every)) as lk:
        t0 = time.monotonic()
        for _ in range(10):
            emulator.inject_corrupt()
        assert wait_until(lambda: lk.stats().crc_errors == 10, 1.0)
        time.sleep(0.1)
        for _ in range(20):
            emulator.inject_corrupt()
            time.sleep(0.01)
        assert wait_until(lambda: lk.stats().crc_errors == 30, 1.0)
        # what was held back comes out within `every` of the last rejection (however late the
        # link's thread runs): summed up, nothing is lost
        assert wait_until(lambda: sum(counts()) == 30, every + 5.0), logged()
        elapsed = time.monotonic() - t0
    lines = logged()
    # the first line at once, then at most one every `every` s: 2 here, not 30 (more only when
    # this machine made the 30 frames take longer than `every` to arrive)
    assert 2 <= len(lines) <= 1 + elapsed / every, (lines, elapsed)
    assert "bad CRC" in lines[0] and counts()[0] <= 10  # the first at once, with what came with it


def test_a_held_back_rejection_line_breaks_down_everything_it_counts(
    emulator: Any, caplog: pytest.LogCaptureFixture
) -> None:
    """Issue 26 item 10: the line summing what a throttle window held back gave its total, but the
    breakdown of the last increment only ("8 frames rejected (bad CRC 0, malformed 1, ...)")."""
    caplog.set_level(logging.WARNING, logger="hal.kobot.mcu")
    with McuLink(config(emulator, fault_log_every=0.8)) as lk:
        emulator.inject_corrupt()  # the first line, at once
        assert wait_until(lambda: lk.stats().crc_errors == 1, 1.0)
        for _ in range(5):  # then, within the window, five of one kind and three of another
            emulator.inject_corrupt()
            time.sleep(0.01)
        for _ in range(3):
            emulator.inject(b"\x02\x01\x00")  # a COBS frame of one byte: too short for a header
            time.sleep(0.01)
        assert wait_until(lambda: lk.stats().crc_errors == 6, 1.0)
        time.sleep(1.0)
    lines = [r.getMessage() for r in caplog.records if "rejected" in r.getMessage()]
    assert len(lines) == 2, lines
    assert "1 frame rejected (bad CRC 1, malformed 0," in lines[0]
    assert "8 frames rejected (bad CRC 5, malformed 3, unknown type or version 0)" in lines[1], lines[1]


def test_a_host_reconnect_starts_a_new_session_without_counting_loss(mcu_kind: str, motors: Motors) -> None:
    with make_mcu(mcu_kind, Robot(), motors) as mcu:
        for _ in range(3):  # three agents in a row, each with its sequence numbers from 0
            with McuLink(McuLinkConfig(port=mcu.path)) as lk:
                lk.set_wheels(40, 40)
                assert wait_until(lambda: motors.last == (40, 40), 0.3)
                assert wait_until(lambda lk=lk: lk.fresh_report().report.flags & FLAG_CMD_VALID, 0.3)
                assert lk.stats().frames_lost == 0
            assert wait_until(lambda: motors.last == (0, 0), 0.3)  # each one stops at its exit
        lost = mcu.stats()["frames_lost"] if mcu_kind == "firmware" else mcu.decoder.frames_lost
        assert lost == 0 and mcu.watchdog_trips == 0


def test_an_mcu_reset_is_noticed_at_once_and_the_link_comes_back(
    link: McuLink, emulator: Any, motors: Motors
) -> None:
    link.set_wheels(100, 100)
    assert wait_until(lambda: motors.last == (100, 100), 0.2)
    t0 = time.monotonic()
    emulator.reset()  # the MCU reboots: motors off, no session, HEARTBEATs until a HELLO
    assert wait_until(lambda: link.stats().reconnects == 1 and link.fault is None, 2.0)
    assert time.monotonic() - t0 < 0.8  # the HEARTBEAT says so; no need to wait for silence
    time.sleep(0.15)
    assert motors.last == (0, 0)  # the old target is not resumed
    link.set_wheels(30, 30)
    assert wait_until(lambda: motors.last == (30, 30), 0.3)


def test_commands_after_close_write_to_no_other_file(emulator: Any, tmp_path: Path) -> None:
    lk = McuLink(config(emulator))
    lk.start()
    lk.close()
    paths = [tmp_path / f"file-{i}" for i in range(8)]
    fds = [os.open(p, os.O_RDWR | os.O_CREAT) for p in paths]  # take the descriptor numbers just freed
    try:
        lk.stop_motors()  # e.g. a runtime's last stop after the backend closed
        lk.set_wheels(10, 10)
    finally:
        for fd in fds:
            os.close(fd)
    assert all(p.stat().st_size == 0 for p in paths)


def test_ages_count_on_the_robots_clock_too(emulator: Any, motors: Motors) -> None:
    """A HIL run's robot time stands still while a tick waits: a host that reads nothing for
    longer than every age limit then neither calls its data stale, nor drops its target, nor
    reconnects; once the robot's time has moved past the limits, the same silence is a fault."""
    robot_time = [42.0]
    with McuLink(config(emulator), clock=lambda: robot_time[0]) as lk:
        lk.set_wheels(100, 100)
        assert wait_until(lambda: motors.last == (100, 100), 0.5)
        limits = lk.config.max_age, lk.config.command_max_age, lk.config.silence_reconnect
        emulator.silent = True  # what a stalled host sees: no report read
        time.sleep(max(limits) + 0.2)
        assert lk.fault is None and lk.stats().reconnects == 0 and lk.outages == 0
        lk.fresh_report()
        assert motors.last == (100, 100)  # the target still goes out: no STOP was sent
        robot_time[0] += lk.config.max_age + 0.1
        assert lk.fault is not None and "old" in lk.fault
        with pytest.raises(BackendFault, match="old"):
            lk.fresh_report()
        assert wait_until(lambda: motors.last == (0, 0), 0.5)
