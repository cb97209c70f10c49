"""An emulated microcontroller speaking protocol v1 on a pseudo-terminal.

The host side (:class:`hal.kobot.mcu.McuLink`) opens :attr:`McuEmulator.path` as if it were
the real serial port.  What the emulator senses and what its motors do come from two
callbacks, so it can be bound to anything (a simulated robot, a test double).  It behaves
as docs/mcu-protocol.md specifies and as the firmware in ``firmware/`` does: HEARTBEATs until
the first HELLO in its version, then SENSOR reports; every HELLO answered; WHEELS applied (and
ignored before the first HELLO); the motors stopped (wheel callback with zeros, an ERROR
WATCHDOG and the SENSOR watchdog flag) ``watchdog`` seconds after the last WHEELS or HEARTBEAT
while a non-zero speed is applied; rejected frames reported by rate-limited ERRORs.
For tests it can go silent, inject garbage or corrupted frames, lose WHEELS frames, reboot,
and be unplugged and plugged back in (with ``link_path``, a stable symlink to the current pty,
like udev's ``/dev/serial/by-id``).
"""

from __future__ import annotations

import contextlib
import math
import os
import select
import threading
import time
import tty
from collections import deque
from collections.abc import Callable
from typing import NamedTuple

from hal.kobot.protocol import (
    FLAG_CMD_VALID,
    FLAG_WATCHDOG,
    NO_RAB,
    PROTOCOL_VERSION,
    Decoder,
    Error,
    ErrorCode,
    Heartbeat,
    Hello,
    HelloReply,
    Message,
    MsgType,
    RabReading,
    SensorReport,
    Wheels,
    cobs_decode,
    cobs_encode,
    encode,
)

#: rejection ERROR codes and the decoder counts behind them
_REJECTIONS: dict[ErrorCode, Callable[[Decoder], int]] = {
    ErrorCode.BAD_FRAME: lambda d: d.crc_errors + d.malformed - d.bad_length,
    ErrorCode.UNKNOWN_TYPE: lambda d: d.unknown_type,
    ErrorCode.BAD_LENGTH: lambda d: d.bad_length,
    ErrorCode.UNSUPPORTED_VERSION: lambda d: d.bad_version,
}


class SensorValues(NamedTuple):
    """What the sensor callback returns: raw floor values, cumulative encoder counts, RAB ring."""

    floor: tuple[int, int, int, int] = (0, 0, 0, 0)
    encoder_left: int = 0
    encoder_right: int = 0
    rab: tuple[RabReading, ...] = (NO_RAB,) * 8


class McuEmulator:
    """The MCU end of a pty; ``start()``, hand :attr:`path` to the host, ``close()``.

    ``sensors`` is called once per report and ``on_wheels(left_mm_s, right_mm_s)`` on every
    applied command, both on the emulator's thread.
    """

    def __init__(
        self,
        sensors: Callable[[], SensorValues] = SensorValues,
        on_wheels: Callable[[int, int], None] = lambda left, right: None,
        *,
        report_period: float = 0.02,
        watchdog: float = 0.3,
        heartbeat_period: float = 0.2,
        error_interval: float = 1.0,
        firmware_version: tuple[int, int, int] = (1, 0, 0),
        protocol_version: int = PROTOCOL_VERSION,
        link_path: str | None = None,
    ) -> None:
        self._sensors, self._on_wheels = sensors, on_wheels
        self.report_period, self.watchdog = report_period, watchdog
        self.heartbeat_period, self.error_interval = heartbeat_period, error_interval
        self.firmware_version, self.protocol_version = firmware_version, protocol_version
        self.link_path = link_path
        #: While True nothing is transmitted; commands are still received and applied.
        self.silent = False
        self.wheels_rx = self.heartbeats_rx = self.hellos_rx = self.watchdog_trips = 0
        self.frames_tx = self.tx_dropped = 0
        #: the longest time between two passes of the loop so far (the host's scheduling; seconds)
        self.max_pass_s = 0.0
        #: when each WHEELS frame arrived (also the ones lost by drop_wheels), and each deadman trip
        self.wheels_arrivals: deque[float] = deque(maxlen=100_000)
        self.trip_log: deque[float] = deque(maxlen=1000)
        #: when an empty frame (a 0x00 right after another, or first on the line) arrived: the
        #: host sends one on every opening of the port (docs/mcu-protocol.md §7), so these time
        #: its handshake attempts (and the ends of any frame it wrote short)
        self.empty_frames: deque[float] = deque(maxlen=1000)
        self._rx_last = 0  # the last byte received: the line starts as if after a delimiter
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._fds: tuple[int, int] | None = None
        self._pty_path = ""
        self._drop_wheels = 0
        self._fragment = False  # a frame went out short
        self._reset = threading.Event()
        self._boot()

    def _boot(self) -> None:
        """The state after power-up: motors stopped, deadman disarmed, no session."""
        self.decoder = Decoder(self.protocol_version, session=MsgType.HELLO)
        self.wheels = (0, 0)
        self._tx_seq = 0
        self._streaming = False  # a HELLO in our version arrived since boot
        self._armed = False  # the deadman guards a non-zero speed
        self._tripped = False  # the watchdog stopped the motors and no WHEELS came since
        self._last_cmd = 0.0
        self._cmd_seq: int | None = None  # the last WHEELS of this session
        self._t0 = time.monotonic()
        self._next_heartbeat = self._t0
        self._rejected = dict.fromkeys(_REJECTIONS, 0)  # counter values already reported
        self._rejection_sent: dict[ErrorCode, float] = {}

    @property
    def path(self) -> str:
        """The device path the host should open (the symlink when ``link_path`` is set)."""
        return self.link_path or self._pty_path

    def start(self) -> McuEmulator:
        """Create the pty and start serving it on a thread."""
        self.plug()
        self._thread = threading.Thread(target=self._run, name="mcu-emulator", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop the thread and remove the pty (and symlink)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self.unplug()

    def alive(self) -> bool:
        """True while the emulator's thread runs."""
        return self._thread is not None and self._thread.is_alive()

    def __enter__(self) -> McuEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def unplug(self) -> None:
        """Close the pty as a USB unplug would: the host's next read or write fails."""
        with self._lock:
            fds, self._fds = self._fds, None
            self._streaming = False
        if self.link_path:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.link_path)
        if fds is not None:
            for fd in fds:
                os.close(fd)

    def plug(self) -> None:
        """Create a fresh pty (a new /dev/pts/N) and point ``link_path`` at it."""
        if self._fds is not None:
            self.unplug()
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no line editing before the host configures the port
        os.set_blocking(master, False)
        self._pty_path = os.ttyname(slave)
        if self.link_path:
            tmp = f"{self.link_path}.tmp"
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
            os.symlink(self._pty_path, tmp)
            os.replace(tmp, self.link_path)
        with self._lock:
            # The emulator keeps the slave open too, so the master survives the host closing it.
            self._fds = (master, slave)

    def inject(self, data: bytes) -> None:
        """Send raw bytes (garbage) to the host."""
        self._write(data)

    def inject_corrupt(self, msg: Message | None = None) -> None:
        """Send one frame whose CRC cannot match (one payload byte flipped)."""
        payload = bytearray(cobs_decode(self._next_frame(msg or Heartbeat())[:-1]) or b"")
        payload[-1] ^= 0x01  # a CRC byte: the frame stays well-formed, only its CRC is wrong
        self._write(cobs_encode(bytes(payload)) + b"\x00")

    def send(self, msg: Message) -> None:
        """Send one message (e.g. an Error) with the emulator's next sequence number."""
        if self._write(self._next_frame(msg)):
            self.frames_tx += 1

    def drop_wheels(self, n: int) -> None:
        """Lose the next ``n`` WHEELS frames from the host, as a noisy wire would."""
        with self._lock:
            self._drop_wheels = n

    def reset(self) -> None:
        """Reboot: motors stopped, sequence numbers and clock from zero, no session until a HELLO."""
        self._reset.set()
        deadline = time.monotonic() + 2.0
        while self._reset.is_set() and self._thread is not None and time.monotonic() < deadline:
            time.sleep(0.001)

    # ------------------------------------------------------------------ the thread
    def _run(self) -> None:
        next_report = last_pass = time.monotonic()
        while not self._stop.is_set():
            if self._reset.is_set():
                self._boot()
                self._apply((0, 0))
                self._reset.clear()
            wake = min(next_report, self._last_cmd + self.watchdog) if self._armed else next_report
            timeout = max(0.0, min(wake - time.monotonic(), 0.01))
            data = b""
            with self._lock:  # the fds are not closed while we wait on them
                if self._fds is not None:
                    try:
                        ready, _, _ = select.select([self._fds[0]], [], [], timeout)
                        data = os.read(self._fds[0], 4096) if ready else b""
                    except OSError:
                        pass
            if data:
                self._receive(data)
            elif self._fds is None:
                self._stop.wait(0.01)
            now = time.monotonic()
            self.max_pass_s, last_pass = max(self.max_pass_s, now - last_pass), now
            self._check_watchdog(now)
            if now >= next_report:
                next_report = max(next_report + self.report_period, now)
                if self._streaming:
                    self._report(now)
            if not self._streaming and now >= self._next_heartbeat:
                self._next_heartbeat = now + self.heartbeat_period
                self.send(Heartbeat())
            self._report_rejections(now)

    def _receive(self, data: bytes) -> None:
        if 0 in data:
            now, before = time.monotonic(), bytes([self._rx_last]) + data[:-1]
            self.empty_frames.extend(now for b, prev in zip(data, before, strict=True) if b == prev == 0)
        self._rx_last = data[-1]
        for frame in self.decoder.feed(data):
            msg = frame.msg
            if isinstance(msg, Hello):
                self.hellos_rx += 1
                self.send(HelloReply(self.protocol_version, self.firmware_version, frame.seq))
                if frame.version == self.protocol_version:  # a session: the old one's command is forgotten
                    self._streaming, self._cmd_seq = True, None
            elif frame.version != self.protocol_version or not self._streaming:
                continue  # a foreign HELLO_REPLY, or WHEELS / HEARTBEAT before the first HELLO
            elif isinstance(msg, Wheels):
                self.wheels_arrivals.append(time.monotonic())
                with self._lock:
                    if self._drop_wheels > 0:
                        self._drop_wheels -= 1
                        continue
                self.wheels_rx += 1
                self._last_cmd, self._cmd_seq = time.monotonic(), frame.seq
                self._armed, self._tripped = (msg.left_mm_s, msg.right_mm_s) != (0, 0), False
                self._apply((msg.left_mm_s, msg.right_mm_s))
            elif isinstance(msg, Heartbeat):
                self.heartbeats_rx += 1
                self._last_cmd = time.monotonic()  # restarts the timer; only WHEELS re-arms it

    def _report_rejections(self, now: float) -> None:
        """At most one ERROR per rejection code per ``error_interval``, counting the frames."""
        for code, counted in _REJECTIONS.items():
            count = counted(self.decoder)
            new = count - self._rejected[code]
            if new and now - self._rejection_sent.get(code, -math.inf) >= self.error_interval:
                self._rejected[code] = count
                self._rejection_sent[code] = now
                self.send(Error(code, f"{new} frame{'' if new == 1 else 's'} rejected"))

    def _check_watchdog(self, now: float) -> None:
        if self._armed and now - self._last_cmd >= self.watchdog:
            self._armed, self._tripped = False, True
            self.watchdog_trips += 1
            self.trip_log.append(now)
            self._apply((0, 0))
            self.send(
                Error(ErrorCode.WATCHDOG, f"no command for {self.watchdog * 1e3:.0f} ms: motors stopped")
            )

    def _apply(self, wheels: tuple[int, int]) -> None:
        self.wheels = wheels
        self._on_wheels(*wheels)

    def _report(self, now: float) -> None:
        v = self._sensors()
        flags = (FLAG_WATCHDOG if self._tripped else 0) | (0 if self._cmd_seq is None else FLAG_CMD_VALID)
        self.send(
            SensorReport(
                mcu_time_ms=int((now - self._t0) * 1000) & 0xFFFFFFFF,
                floor=v.floor,
                encoder_left=v.encoder_left,
                encoder_right=v.encoder_right,
                rab=v.rab,
                cmd_seq=self._cmd_seq or 0,
                flags=flags,
            )
        )

    def _next_frame(self, msg: Message) -> bytes:
        with self._lock:
            seq, self._tx_seq = self._tx_seq, (self._tx_seq + 1) & 0xFFFF
        return encode(msg, seq, version=self.protocol_version)

    def _write(self, data: bytes) -> bool:
        """Write to the host; never wait: drop (and count) what does not fit, as a UART would.

        After a frame went out short, the next one starts with a 0x00 that ends the fragment.
        """
        with self._lock:
            if self.silent or self._fds is None:
                return False
            if self._fragment:
                data = b"\x00" + data
            try:
                written = os.write(self._fds[0], data)
            except OSError:  # BlockingIOError included: nobody is reading
                written = 0
            if written < len(data) and written > 0:
                self._fragment = True
            elif written == len(data):
                self._fragment = False
        if written < len(data):
            self.tx_dropped += 1
        return written == len(data)
