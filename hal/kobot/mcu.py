"""The host side of the microcontroller link: protocol v1 (``docs/mcu-protocol.md``) over pyserial.

One background thread owns the port: it handshakes, reads sensor reports, repeats the
current wheel command every ``keepalive_period`` (the MCU stops the motors when no valid
command has arrived for 300 ms, so the host must refresh well faster than that, whatever its
control period), and reopens the port with a backoff after an unplug, an I/O error, a silent
MCU or an MCU that restarted.  It sleeps in ``select`` until a byte arrives, the next
keepalive is due or a new target is set, so a command goes out at once and an idle link costs
nothing.  Stale sensor data is a fault: :meth:`McuLink.fresh_report` raises
:class:`~hal.backend.BackendFault`, and the link itself commands zero speed and forgets the
last target until the runtime sets a new one.  Rejected frames and the MCU's ERROR reports
are logged at once and then at most every ``fault_log_every`` seconds, with counts.

Ages (of the sensor data, of the runtime's target, of a silence) are judged on two clocks: the
wall clock and the robot's ``clock``.  On a robot they are the same (``time.monotonic``); a
hardware-in-the-loop run passes simulated time, which stands still while a tick waits, so a host
that is slow (loaded, emulated, preempted together with the MCU it talks to) never makes current
data look stale or a fresh target look expired.  The I/O pacing (keepalives, handshake, backoff)
is always the wall clock's: the MCU's deadman is.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import select
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

from hal.backend import BackendFault
from hal.config import require
from hal.kobot.protocol import (
    PROTOCOL_VERSION,
    Decoder,
    Error,
    ErrorCode,
    Frame,
    Heartbeat,
    Hello,
    HelloReply,
    Message,
    MsgType,
    SensorReport,
    Wheels,
    encode,
)

log = logging.getLogger(__name__)

_HELLO_RETRY = 0.1  # s between HELLOs during a handshake
_STOP = Wheels(0, 0)


@dataclass(frozen=True)
class McuLinkConfig:
    """Where the MCU is and the link's timing (seconds).  The MCU's own watchdog is 300 ms."""

    port: str = "/dev/ttyACM0"
    baud: int = 115200
    max_age: float = 0.3  # sensor data older than this is a fault
    #: the wheel command is re-sent this often: two lost in a row leave the MCU 3 x 50 ms plus
    #: jitter without one, well inside its 300 ms deadman (docs/mcu-protocol.md §8)
    keepalive_period: float = 0.05
    command_max_age: float = 1.0  # a target not renewed by the runtime for this long becomes zero
    handshake_timeout: float = 0.5
    silence_reconnect: float = 1.0  # no SENSOR report for this long: reopen the port
    backoff_initial: float = 0.05
    backoff_max: float = 1.0  # also the pace of retries while the MCU speaks another version
    max_wheel_mm_s: int = 500  # a safety rail; the MCU applies its own limit too
    fault_log_every: float = 10.0  # at most one log line this often about rejected frames

    def __post_init__(self) -> None:
        require(self.baud > 0, "baud", self.baud, "> 0")
        require(0 < self.keepalive_period <= 0.1, "keepalive_period", self.keepalive_period, "in (0, 0.1]")
        for key in ("max_age", "command_max_age", "handshake_timeout", "silence_reconnect"):
            require(getattr(self, key) > 0, key, getattr(self, key), "> 0")
        ok = 0 < self.backoff_initial <= self.backoff_max
        require(ok, "backoff_initial", self.backoff_initial, "in (0, backoff_max]")
        require(0 < self.max_wheel_mm_s <= 32767, "max_wheel_mm_s", self.max_wheel_mm_s, "in 1..32767")
        require(self.fault_log_every > 0, "fault_log_every", self.fault_log_every, "> 0")


class TimedReport(NamedTuple):
    """A sensor report with its sequence number and host receive time (``time.monotonic``)."""

    report: SensorReport
    rx_time: float
    seq: int


@dataclass(frozen=True)
class LinkStats:
    """Counters since the link was created (``frames_lost`` from sequence-number gaps)."""

    frames_rx: int
    frames_tx: int
    tx_dropped: int  # frames the port could not take at once (never waited for)
    crc_errors: int
    malformed: int
    unsupported: int
    frames_lost: int
    reconnects: int
    disconnects: int
    mcu_errors: int


class _LinkDown(Exception):
    """The session ended; the message says why."""


class _Throttled:
    """A log line at once, then at most one per ``every`` seconds summing what came meanwhile.

    ``describe(parts)``, when given, writes the line's breakdown from the per-kind counts
    summed over the whole window (``add(..., parts=...)``), not from the last one alone.
    """

    def __init__(
        self,
        every: float,
        emit: Callable[[int, str], None],
        describe: Callable[[list[int]], str] | None = None,
    ) -> None:
        self.every, self.emit, self.describe = every, emit, describe
        self.pending = 0
        self.detail = ""
        self.parts: list[int] = []
        self._next = -math.inf

    def add(self, now: float, count: int, detail: str = "", parts: Sequence[int] = ()) -> None:
        self.pending += count
        self.detail = detail
        self.parts = [a + b for a, b in zip(self.parts or [0] * len(parts), parts, strict=True)]
        self.flush(now)

    def flush(self, now: float) -> None:
        if self.pending and now >= self._next:
            detail = self.describe(self.parts) if self.describe is not None else self.detail
            self.emit(self.pending, detail)
            self.pending = 0
            self.parts = []
            self._next = now + self.every


def _rejected_detail(parts: list[int]) -> str:
    crc, malformed, unsupported = parts
    return f"bad CRC {crc}, malformed {malformed}, unknown type or version {unsupported}"


class McuLink:
    """The microcontroller over a serial port: ``start()``, ``set_wheels()``, ``fresh_report()``."""

    def __init__(
        self,
        config: McuLinkConfig | None = None,
        host_version: tuple[int, int, int] = (0, 1, 0),
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        """``clock``: the robot's time, by which ages count too (see the module docstring)."""
        self.config = config or McuLinkConfig()
        self.clock = clock
        self._hello = Hello(PROTOCOL_VERSION, host_version)
        self._decoder = Decoder(session=MsgType.HELLO_REPLY)  # loss is counted from the handshake on
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._kick = threading.Event()
        self._ready = threading.Event()
        self._wake_lock = threading.Lock()
        self._wake_r = self._wake_w = -1  # a pipe that wakes the I/O thread (new target, close())
        self._thread: threading.Thread | None = None
        self._target: Wheels | None = None
        self._target_time = (0.0, 0.0)  # (wall, robot) stamps, as _rx_robot and _session_start
        self._latest: TimedReport | None = None
        self._rx_robot = 0.0  # the robot's time when the latest report arrived
        self._session_start = (0.0, 0.0)
        self._connected = False
        self._down_reason = "not started"
        self._mismatch: str | None = None
        self._mismatch_since = 0.0
        self._mcu: HelloReply | None = None
        self._last_error: Error | None = None
        self._tx_seq = 0
        self._outages = 0
        self._outage_since: float | None = None
        self._outage_reason: str | None = None
        self._sessions = 0
        self._frames_tx = self._tx_dropped = self._disconnects = self._mcu_errors = 0
        self._fragment = False  # a frame went out short: the next one starts with 0x00
        every = self.config.fault_log_every
        self._rejected = (0, 0, 0)
        self._reject_log = _Throttled(every, self._log_rejected, _rejected_detail)
        self._error_logs: dict[int, _Throttled] = {}

    # ------------------------------------------------------------------ public API
    def start(self, timeout: float = 2.0, mismatch_timeout: float | None = None) -> HelloReply:
        """Open the port, handshake and wait for a first sensor report, or raise BackendFault.

        An MCU that answers in another protocol version fails the start at once, or, with
        ``mismatch_timeout``, is retried slowly for that long (a firmware update may follow).
        """
        if self._thread is not None:
            raise RuntimeError("McuLink already started")
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        self._thread = threading.Thread(target=self._run, name=f"mcu-link {self.config.port}", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + timeout
        while not self._ready.wait(0.01):
            if self._mismatch:  # once an MCU of another version answered, wait for an update
                if mismatch_timeout is None:
                    deadline = 0.0
                else:
                    deadline = max(deadline, self._mismatch_since + mismatch_timeout)
            if time.monotonic() > deadline:
                reason = self._mismatch or self.fault
                self.close()
                raise BackendFault(f"microcontroller on {self.config.port}: {reason}")
        assert self._mcu is not None
        return self._mcu

    def close(self) -> None:
        """Command zero speed, stop the thread and release the port; safe to call twice."""
        self._stop.set()
        self._wake()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        self._down_reason = "link closed"

    def set_wheels(self, left_mm_s: float, right_mm_s: float) -> None:
        """Set the wheel speed target (mm/s, clamped); sent now and repeated until changed."""
        lim = self.config.max_wheel_mm_s
        target = Wheels(*(max(-lim, min(lim, round(v))) for v in (left_mm_s, right_mm_s)))
        with self._lock:
            self._target, self._target_time = target, self._stamp()
        self._kick.set()
        self._wake()

    def stop_motors(self) -> None:
        """Command zero speed at once; safe at any time, also while disconnected."""
        self.set_wheels(0, 0)

    def latest(self) -> TimedReport | None:
        """The newest sensor report, however old (None before the first)."""
        return self._latest

    def fresh_report(self) -> TimedReport:
        """The newest sensor report; BackendFault if the link is down or the data is stale."""
        latest, fault = self._latest, self.fault
        if fault is not None or latest is None:
            raise BackendFault(f"microcontroller on {self.config.port}: {fault}")
        return latest

    @property
    def fault(self) -> str | None:
        """Why the sensor data cannot be trusted now, or None when it can."""
        if not self._connected:
            return self._mismatch or self._down_reason
        latest = self._latest
        if latest is None:
            return "no sensor report yet"
        age = self._age((latest.rx_time, self._rx_robot))
        if age > self.config.max_age:
            return f"sensor data is {age * 1e3:.0f} ms old (max {self.config.max_age * 1e3:.0f} ms)"
        return None

    @property
    def outages(self) -> int:
        """Episodes since the first session in which the sensor data could not be trusted
        (session lost, data stale), whether or not anybody read meanwhile."""
        return self._outages

    @property
    def outage_since(self) -> float | None:
        """When the current outage began (``time.monotonic``), or None while the data is good."""
        return self._outage_since

    @property
    def outage_reason(self) -> str | None:
        """Why the last outage began or went on (kept after it ended)."""
        return self._outage_reason

    @property
    def connected(self) -> bool:
        """True while a handshaken session is up."""
        return self._connected

    @property
    def mcu(self) -> HelloReply | None:
        """The MCU's answer to the last successful handshake (firmware and protocol version)."""
        return self._mcu

    @property
    def last_error(self) -> Error | None:
        """The last ERROR message received from the MCU."""
        return self._last_error

    def stats(self) -> LinkStats:
        """A snapshot of the counters."""
        d = self._decoder
        return LinkStats(
            frames_rx=d.frames,
            frames_tx=self._frames_tx,
            tx_dropped=self._tx_dropped,
            crc_errors=d.crc_errors,
            malformed=d.malformed,
            unsupported=d.unsupported,
            frames_lost=d.frames_lost,
            reconnects=max(0, self._sessions - 1),
            disconnects=self._disconnects,
            mcu_errors=self._mcu_errors,
        )

    def __enter__(self) -> McuLink:
        if self._thread is None:
            self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ the thread
    def _run(self) -> None:
        backoff = self.config.backoff_initial
        try:
            while not self._stop.is_set():
                ser = None
                try:
                    ser = self._open()
                    self._handshake(ser)
                    backoff = self.config.backoff_initial
                    self._serve(ser)
                except (OSError, _LinkDown) as exc:  # serial.SerialException is an OSError
                    self._session_down(str(exc))
                except Exception as exc:  # never let the thread die silently
                    log.exception("mcu link: unexpected error")
                    self._session_down(f"unexpected error: {exc!r}")
                finally:
                    if ser is not None:
                        self._close_port(ser)
                if self._mismatch:  # retry slowly: a firmware update may follow
                    backoff = self.config.backoff_max
                if not self._stop.is_set():
                    self._stop.wait(backoff)
                    backoff = min(2 * backoff, self.config.backoff_max)
        finally:
            with self._wake_lock:  # never write to a closed (and maybe reused) descriptor
                for fd in (self._wake_r, self._wake_w):
                    with contextlib.suppress(OSError):
                        os.close(fd)
                self._wake_r = self._wake_w = -1

    def _open(self) -> Any:
        import serial  # lazily: the rest of the project must import without pyserial

        ser = serial.Serial(self.config.port, self.config.baud, timeout=0, write_timeout=0.2, exclusive=True)
        ser.reset_input_buffer()
        self._decoder.reset()
        ser.write(b"\x00")  # terminate whatever partial frame the MCU may hold
        self._fragment = False
        return ser

    def _read(self, ser: Any, timeout: float) -> bytes:
        """What the port has within ``timeout`` s (b"" when nothing came or we were woken)."""
        fd = ser.fileno()
        ready, _, _ = select.select([fd, self._wake_r], [], [], max(0.0, timeout))
        if self._wake_r in ready:
            with contextlib.suppress(OSError):
                os.read(self._wake_r, 512)
        if fd not in ready:
            return b""
        data = os.read(fd, 4096)
        if not data:
            raise _LinkDown("the port reports data but returned none (unplugged?)")
        return data

    def _handshake(self, ser: Any) -> None:
        now = time.monotonic()
        deadline = now + self.config.handshake_timeout
        sent: set[int] = set()
        next_hello = now
        while now < deadline and not self._stop.is_set():
            if now >= next_hello:
                sent.add(self._send(ser, self._hello))
                next_hello = now + _HELLO_RETRY
            frames = self._decoder.feed(self._read(ser, min(next_hello, deadline) - now))
            now = time.monotonic()
            for k, frame in enumerate(frames):
                reply = frame.msg
                if isinstance(reply, HelloReply) and reply.echo_seq in sent:
                    if reply.protocol_version != PROTOCOL_VERSION or frame.version != PROTOCOL_VERSION:
                        self._version_mismatch(reply.protocol_version, now)
                    self._mcu, self._mismatch = reply, None
                    self._sessions += 1
                    self._session_start = (now, self.clock())
                    self._connected = True
                    log.info("mcu link up on %s: firmware %s", self.config.port, reply.firmware_version)
                    for rest in frames[k + 1 :]:  # e.g. the first SENSOR report, read in the same chunk
                        self._handle(rest, now)
                    return
        raise _LinkDown(f"no HELLO_REPLY within {self.config.handshake_timeout:.2f} s")

    def _version_mismatch(self, version: int, now: float) -> None:
        reason = f"MCU speaks protocol v{version}, host v{PROTOCOL_VERSION}: motors never commanded"
        if self._mismatch != reason:
            log.error(
                "mcu link on %s: %s; retrying every %g s", self.config.port, reason, self.config.backoff_max
            )
            self._mismatch, self._mismatch_since = reason, now
        raise _LinkDown(reason)

    def _serve(self, ser: Any) -> None:
        period = self.config.keepalive_period
        next_keepalive = time.monotonic()  # WHEELS at once after the handshake (zero after a reconnect)
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_keepalive or self._kick.is_set():
                self._kick.clear()
                self._send(ser, self._command(now))
                if now >= next_keepalive:  # on a fixed cadence, so that late sends do not add up
                    next_keepalive += period
                    if next_keepalive <= now:
                        next_keepalive = now + period
            data = self._read(ser, next_keepalive - now)
            now = time.monotonic()
            if data:
                for frame in self._decoder.feed(data):
                    self._handle(frame, now)
            self._note_rejections(now)
            latest = self._latest
            rx = None if latest is None else (latest.rx_time, self._rx_robot)
            if rx is not None and (age := self._age(rx, now)) > self.config.max_age:
                self._outage(f"sensor data is {age * 1e3:.0f} ms old", now)
            heard = self._session_start if rx is None or rx[0] < self._session_start[0] else rx
            if (silence := self._age(heard, now)) > self.config.silence_reconnect:
                raise _LinkDown(f"no sensor report for {silence:.2f} s")
        self._send(ser, _STOP)

    def _handle(self, frame: Frame, now: float) -> None:
        msg = frame.msg
        if isinstance(msg, SensorReport):
            self._rx_robot = self.clock()
            self._latest = TimedReport(msg, now, frame.seq)
            self._outage_since = None
            if not self._ready.is_set():
                self._ready.set()
        elif isinstance(msg, Error):
            self._last_error = msg
            self._mcu_errors += 1
            throttle = self._error_logs.get(msg.code)
            if throttle is None:
                throttle = self._error_logs[msg.code] = _Throttled(
                    self.config.fault_log_every,
                    lambda n, text, code=msg.code: self._log_mcu_error(code, n, text),
                )
            throttle.add(now, 1, msg.text)
        elif isinstance(msg, Heartbeat):  # sent only before the first HELLO after boot
            raise _LinkDown("the MCU restarted (a HEARTBEAT during the session)")

    def _note_rejections(self, now: float) -> None:
        d = self._decoder
        counts = (d.crc_errors, d.malformed, d.unsupported)
        if counts != self._rejected:
            new = [a - b for a, b in zip(counts, self._rejected, strict=True)]
            self._rejected = counts
            self._reject_log.add(now, sum(new), parts=new)
        elif self._reject_log.pending:
            self._reject_log.flush(now)
        for throttle in self._error_logs.values():
            if throttle.pending:
                throttle.flush(now)

    def _log_rejected(self, n: int, detail: str) -> None:
        every = self.config.fault_log_every
        log.warning(
            "mcu link on %s: %d frame%s rejected (%s); such lines come at most every %g s",
            self.config.port,
            n,
            "" if n == 1 else "s",
            detail,
            every,
        )

    def _log_mcu_error(self, code: int, n: int, text: str) -> None:
        name = ErrorCode(code).name if code in ErrorCode._value2member_map_ else "firmware-specific"
        times = "" if n == 1 else f" ({n} times since the last line)"
        log.warning("mcu error 0x%02x %s: %s%s", code, name, text, times)

    def _command(self, now: float) -> Wheels:
        """What to send now: the target, or zero when it expired or the sensor data is stale."""
        with self._lock:
            if self._target is not None and (
                self.fault is not None or self._age(self._target_time, now) > self.config.command_max_age
            ):
                self._target = None
            return self._target or _STOP

    def _send(self, ser: Any, msg: Message) -> int:
        """Hand one frame to the port without waiting (docs/mcu-protocol.md §1); its seq."""
        seq = self._tx_seq
        self._tx_seq = (seq + 1) & 0xFFFF
        data = encode(msg, seq)
        if self._fragment:
            data = b"\x00" + data  # ends the fragment a short write left
        try:
            n = os.write(ser.fileno(), data)  # pyserial keeps the fd non-blocking
        except BlockingIOError:  # the device takes nothing now: the frame is lost, not waited for
            n = 0
        if n == len(data):
            self._frames_tx += 1
            self._fragment = False
        else:
            self._tx_dropped += 1
            self._fragment = self._fragment or n > 0
        return seq

    def _stamp(self) -> tuple[float, float]:
        """Now on the wall clock and on the robot's."""
        return time.monotonic(), self.clock()

    def _age(self, stamp: tuple[float, float], now: float | None = None) -> float:
        """How old a ``_stamp()`` is: the lesser of its wall and robot ages (``now``: the wall's)."""
        wall = (time.monotonic() if now is None else now) - stamp[0]
        return min(wall, self.clock() - stamp[1])

    def _wake(self) -> None:
        with self._wake_lock, contextlib.suppress(OSError):  # full: it is awake anyway
            if self._wake_w >= 0:
                os.write(self._wake_w, b"\0")

    def _outage(self, reason: str, now: float) -> None:
        self._outage_reason = reason
        if self._outage_since is None:
            self._outage_since = now
            self._outages += 1

    def _session_down(self, reason: str) -> None:
        if self._sessions:  # after the first session: an outage (before it, start() reports)
            self._outage(reason, time.monotonic())
        if reason != self._mismatch:
            self._mismatch = None
        if self._connected:
            self._disconnects += 1
            log.warning("mcu link on %s lost: %s", self.config.port, reason)
        self._connected = False
        self._down_reason = reason
        with self._lock:
            self._target = None

    def _close_port(self, ser: Any) -> None:
        self._connected = False
        with contextlib.suppress(OSError):
            ser.close()
