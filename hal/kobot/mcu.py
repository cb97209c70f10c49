"""The host side of the microcontroller link: protocol v1 (``docs/mcu-protocol.md``) over pyserial.

One background thread owns the port: it handshakes, reads sensor reports, repeats the
current wheel command every ``keepalive_period`` (the MCU stops the motors when no valid
command has arrived for 300 ms, so the host must refresh faster than that, whatever its
control period), and reopens the port with a backoff after an unplug, an I/O error or a
silent MCU.  Stale sensor data is a fault: :meth:`McuLink.fresh_report` raises
:class:`~hal.backend.BackendFault` so the runtime stops the motors, and the link itself
commands zero speed and forgets the last target until the runtime sets a new one.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from dataclasses import dataclass
from typing import Any, NamedTuple

from hal.backend import BackendFault
from hal.config import require
from hal.kobot.protocol import (
    PROTOCOL_VERSION,
    Decoder,
    Error,
    Frame,
    Hello,
    HelloReply,
    Message,
    SensorReport,
    Wheels,
    encode,
)

log = logging.getLogger(__name__)

_READ_TIMEOUT = 0.01  # s; bounds the latency of a new wheel command and of stop()
_HELLO_RETRY = 0.1  # s between HELLOs during a handshake
_STOP = Wheels(0, 0)


@dataclass(frozen=True)
class McuLinkConfig:
    """Where the MCU is and the link's timing (seconds).  The MCU's own watchdog is 300 ms."""

    port: str = "/dev/ttyACM0"
    baud: int = 115200
    max_age: float = 0.3  # sensor data older than this is a fault
    keepalive_period: float = 0.1  # the wheel command is re-sent this often
    command_max_age: float = 1.0  # a target not renewed by the runtime for this long becomes zero
    handshake_timeout: float = 0.5
    silence_reconnect: float = 1.0  # no frame at all for this long: reopen the port
    backoff_initial: float = 0.05
    backoff_max: float = 1.0
    max_wheel_mm_s: int = 500  # a safety rail; the MCU applies its own limit too

    def __post_init__(self) -> None:
        require(self.baud > 0, "baud", self.baud, "> 0")
        require(0 < self.keepalive_period < 0.3, "keepalive_period", self.keepalive_period, "in (0, 0.3)")
        for key in ("max_age", "command_max_age", "handshake_timeout", "silence_reconnect"):
            require(getattr(self, key) > 0, key, getattr(self, key), "> 0")
        ok = 0 < self.backoff_initial <= self.backoff_max
        require(ok, "backoff_initial", self.backoff_initial, "in (0, backoff_max]")
        require(0 < self.max_wheel_mm_s <= 32767, "max_wheel_mm_s", self.max_wheel_mm_s, "in 1..32767")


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
    crc_errors: int
    malformed: int
    unsupported: int
    frames_lost: int
    reconnects: int
    disconnects: int
    mcu_errors: int


class _LinkDown(Exception):
    """The session ended; the message says why."""


class McuLink:
    """The microcontroller over a serial port: ``start()``, ``set_wheels()``, ``fresh_report()``."""

    def __init__(
        self, config: McuLinkConfig | None = None, host_version: tuple[int, int, int] = (0, 1, 0)
    ) -> None:
        self.config = config or McuLinkConfig()
        self._hello = Hello(PROTOCOL_VERSION, host_version)
        self._decoder = Decoder()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._kick = threading.Event()
        self._ready = threading.Event()
        self._thread: threading.Thread | None = None
        self._target: Wheels | None = None
        self._target_time = 0.0
        self._latest: TimedReport | None = None
        self._connected = False
        self._down_reason = "not started"
        self._mismatch: str | None = None
        self._mcu: HelloReply | None = None
        self._last_error: Error | None = None
        self._tx_seq = 0
        self._rx_seq: int | None = None
        self._sessions = 0
        self._frames_tx = self._frames_lost = self._disconnects = self._mcu_errors = 0

    # ------------------------------------------------------------------ public API
    def start(self, timeout: float = 2.0) -> HelloReply:
        """Open the port, handshake and wait for a first sensor report, or raise BackendFault."""
        if self._thread is not None:
            raise RuntimeError("McuLink already started")
        self._thread = threading.Thread(target=self._run, name=f"mcu-link {self.config.port}", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + timeout
        while not self._ready.wait(0.01):
            if self._mismatch or time.monotonic() > deadline:
                reason = self._mismatch or self.fault
                self.close()
                raise BackendFault(f"microcontroller on {self.config.port}: {reason}")
        assert self._mcu is not None
        return self._mcu

    def close(self) -> None:
        """Command zero speed, stop the thread and release the port; safe to call twice."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        self._down_reason = "link closed"

    def set_wheels(self, left_mm_s: float, right_mm_s: float) -> None:
        """Set the wheel speed target (mm/s, clamped); sent now and repeated until changed."""
        lim = self.config.max_wheel_mm_s
        target = Wheels(*(max(-lim, min(lim, round(v))) for v in (left_mm_s, right_mm_s)))
        with self._lock:
            self._target, self._target_time = target, time.monotonic()
        self._kick.set()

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
            return self._down_reason
        latest = self._latest
        if latest is None:
            return "no sensor report yet"
        age = time.monotonic() - latest.rx_time
        if age > self.config.max_age:
            return f"sensor data is {age * 1e3:.0f} ms old (max {self.config.max_age * 1e3:.0f} ms)"
        return None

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
            crc_errors=d.crc_errors,
            malformed=d.malformed,
            unsupported=d.unsupported,
            frames_lost=self._frames_lost,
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
            if not self._stop.is_set():
                self._stop.wait(backoff)
                backoff = min(2 * backoff, self.config.backoff_max)

    def _open(self) -> Any:
        import serial  # lazily: the rest of the project must import without pyserial

        ser = serial.Serial(
            self.config.port, self.config.baud, timeout=_READ_TIMEOUT, write_timeout=0.2, exclusive=True
        )
        ser.reset_input_buffer()
        self._decoder.reset()
        ser.write(b"\x00")  # terminate whatever partial frame the MCU may hold
        return ser

    def _handshake(self, ser: Any) -> None:
        deadline = time.monotonic() + self.config.handshake_timeout
        sent: set[int] = set()
        next_hello = 0.0
        while time.monotonic() < deadline and not self._stop.is_set():
            if time.monotonic() >= next_hello:
                sent.add(self._send(ser, self._hello))
                next_hello = time.monotonic() + _HELLO_RETRY
            frames = self._decoder.feed(ser.read(ser.in_waiting or 1))
            for k, frame in enumerate(frames):
                reply = frame.msg
                if isinstance(reply, HelloReply) and reply.echo_seq in sent:
                    if reply.protocol_version != PROTOCOL_VERSION:
                        self._mismatch = (
                            f"MCU speaks protocol v{reply.protocol_version}, host v{PROTOCOL_VERSION}"
                        )
                        raise _LinkDown(self._mismatch)
                    self._mcu, self._mismatch, self._rx_seq = reply, None, frame.seq
                    self._sessions += 1
                    self._connected = True
                    log.info("mcu link up on %s: firmware %s", self.config.port, reply.firmware_version)
                    now = time.monotonic()
                    for rest in frames[k + 1 :]:  # e.g. the first SENSOR report, read in the same chunk
                        self._handle(rest, now)
                    return
        raise _LinkDown(f"no HELLO_REPLY within {self.config.handshake_timeout:.2f} s")

    def _serve(self, ser: Any) -> None:
        last_rx = time.monotonic()
        next_keepalive = 0.0
        while not self._stop.is_set():
            data = ser.read(ser.in_waiting or 1)
            now = time.monotonic()
            if data:
                for frame in self._decoder.feed(data):
                    last_rx = now
                    self._handle(frame, now)
            if now - last_rx > self.config.silence_reconnect:
                raise _LinkDown(f"MCU silent for {now - last_rx:.2f} s")
            if now >= next_keepalive or self._kick.is_set():
                self._kick.clear()
                self._send(ser, self._command(now))
                next_keepalive = now + self.config.keepalive_period
        self._send(ser, _STOP)

    def _handle(self, frame: Frame, now: float) -> None:
        if self._rx_seq is not None:
            gap = (frame.seq - self._rx_seq - 1) & 0xFFFF
            if gap < 0x8000:
                self._frames_lost += gap
        self._rx_seq = frame.seq
        msg = frame.msg
        if isinstance(msg, SensorReport):
            self._latest = TimedReport(msg, now, frame.seq)
            self._ready.set()
        elif isinstance(msg, Error):
            self._last_error = msg
            self._mcu_errors += 1
            log.warning("mcu error 0x%02x: %s", msg.code, msg.text)

    def _command(self, now: float) -> Wheels:
        """What to send now: the target, or zero when it expired or the sensor data is stale."""
        with self._lock:
            if self._target is not None and (
                self.fault is not None or now - self._target_time > self.config.command_max_age
            ):
                self._target = None
            return self._target or _STOP

    def _send(self, ser: Any, msg: Message) -> int:
        seq = self._tx_seq
        self._tx_seq = (seq + 1) & 0xFFFF
        ser.write(encode(msg, seq))
        self._frames_tx += 1
        return seq

    def _session_down(self, reason: str) -> None:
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
