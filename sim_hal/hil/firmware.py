"""The compiled firmware core as the microcontroller on a pty: build it, run it, drive it.

``firmware/`` holds the C++ firmware; its host build ``kobot-mcu-sim`` runs the portable core
on a pseudo-terminal against a simulated robot (``firmware/host/``).  :func:`build` compiles it
with the system's CMake and C++ compiler (incrementally, into a folder outside the sources'
git-tracked files); :class:`FirmwareMcu` runs it and offers the interface of
:class:`~hal.kobot.mcu_emulator.McuEmulator` that the HIL driver and the tests use, so the
same host code and the same tests run against either microcontroller.  The sensor callback is
polled and what changes is written to the program's control input; the wheel speeds it
applies come back as events (docs/hil.md).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import queue
import shutil
import subprocess
import tempfile
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path

from hal.kobot.mcu_emulator import SensorValues
from hal.kobot.protocol import PROTOCOL_VERSION, Error, Heartbeat, Message, cobs_decode, cobs_encode, encode

BINARY = "kobot-mcu-sim"
#: How long the program may take to answer (open its pty, report its counters, exit when told)
#: before it counts as hung.  Not a deadline: whether it is still running is checked all along,
#: so a dead program fails at once, and a slow one (the sanitizers' start under emulation or on a
#: loaded machine takes seconds) is waited for.
HANG_S = 120.0


class FirmwareUnavailable(RuntimeError):
    """The firmware cannot be built here (no firmware sources, no CMake or no C++ compiler)."""


#: the copy of firmware/ that setup.py puts into the installed package
PACKAGED = Path(__file__).resolve().parent / "firmware_src"
#: what to do when no sources are found (an install from a tree without firmware/)
NO_SOURCES = (
    "no firmware sources found: reinstall the project from its checkout (pip install .), "
    "or set KOBOT_FIRMWARE_DIR to its firmware/ folder, or pass --firmware PATH"
)


def _is_sources(path: Path) -> bool:
    return (path / "CMakeLists.txt").is_file() and (path / "core" / "src").is_dir()


def source_dir() -> Path | None:
    """The firmware sources: ``$KOBOT_FIRMWARE_DIR``, the checkout's ``firmware/`` next to this
    package, the installed package's copy, or ``firmware/`` in the cwd."""
    env = os.environ.get("KOBOT_FIRMWARE_DIR")
    candidates = [Path(env)] if env else []
    candidates += [Path(__file__).resolve().parents[2] / "firmware", PACKAGED, Path.cwd() / "firmware"]
    return next((c for c in candidates if _is_sources(c)), None)


def default_build_dir(source: Path) -> Path:
    """``firmware/build/host`` in a checkout; for the installed copy (site-packages may not be
    writable) a folder under ``$XDG_CACHE_HOME/kobot-agent`` (``~/.cache``) named by its version."""
    if source.resolve() != PACKAGED.resolve():
        return source / "build" / "host"
    from kobot_agent import __version__

    cache = os.environ.get("XDG_CACHE_HOME")
    base = Path(cache) if cache and os.path.isabs(cache) else Path.home() / ".cache"
    return base / "kobot-agent" / f"firmware-{__version__}"


def compiler() -> str | None:
    """A C++ compiler on PATH ($CXX first), or None."""
    for name in (os.environ.get("CXX"), "c++", "g++", "clang++"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def build(
    source: Path | None = None, build_dir: Path | None = None, progress: Callable[[str], None] | None = None
) -> Path:
    """Build the host programs (``kobot-mcu-sim`` and ``core_tests``) and return the simulator.

    The default build folder is :func:`default_build_dir`.  ``progress`` gets a line for each
    step of a build that has work to do (CMake's ``[ 40%] Building ...`` lines): the first build
    takes about a minute.  Raises :class:`FirmwareUnavailable` with a one-line reason when it
    cannot be built here, and ``RuntimeError`` with the compiler's last lines when the build fails.
    """
    source = source or source_dir()
    if source is None:
        raise FirmwareUnavailable(NO_SOURCES)
    cmake = shutil.which("cmake")
    if cmake is None:
        raise FirmwareUnavailable("cmake is not installed")
    if compiler() is None:
        raise FirmwareUnavailable("no C++ compiler (c++, g++ or clang++) is installed")
    build_dir = Path(build_dir or default_build_dir(source))
    build_dir.mkdir(parents=True, exist_ok=True)
    with open(build_dir / ".build.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # one build at a time in a folder
        steps = []
        if not (build_dir / "CMakeCache.txt").is_file():
            release = "-DCMAKE_BUILD_TYPE=RelWithDebInfo"
            steps.append([cmake, "-S", str(source), "-B", str(build_dir), release])
            if progress is not None:
                progress(f"first use: configuring with CMake in {build_dir} (about a minute in all)")
        steps.append([cmake, "--build", str(build_dir), "-j", "2"])
        for cmd in steps:
            _step(cmd, progress)
    return build_dir / BINARY


def _step(cmd: list[str], progress: Callable[[str], None] | None) -> None:
    """Run one build step, handing its progress lines on; RuntimeError with its last lines on failure."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: deque[str] = deque(maxlen=15)
    assert proc.stdout is not None
    for line in proc.stdout:
        lines.append(line.rstrip())
        if progress is not None and line.startswith("["):  # CMake's "[ 40%] Building CXX object ..."
            progress(line.strip())
    if proc.wait() != 0:
        tail = "\n".join(lines)
        raise RuntimeError(f"building the firmware failed ({' '.join(cmd[:2])}):\n{tail}")


def resolve(path: str | Path | None = None, progress: Callable[[str], None] | None = None) -> Path:
    """The simulator to run: ``path`` itself if it is the built program, else built from sources."""
    if path is not None:
        p = Path(path)
        if p.is_file() and os.access(p, os.X_OK):
            return p
        if p.is_dir():
            return build(p, progress=progress)
        raise FirmwareUnavailable(f"{str(p)!r} is neither {BINARY} nor a firmware source folder")
    return build(progress=progress)


class FirmwareCrashed(RuntimeError):
    """The firmware program ended on its own (a sanitizer report, a crash)."""


class FirmwareMcu:
    """``kobot-mcu-sim`` as a microcontroller: ``start()``, hand :attr:`path` to the host, ``close()``.

    ``sensors`` is polled every half ``report_period`` and what changed is sent to the program;
    ``on_wheels(left, right)`` is called for every wheel speed the core applies (every WHEELS,
    every stop), on a reader thread.  With ``external_encoders`` the encoder counts come from
    ``sensors`` (a HIL run reports the world's motion); otherwise from the simulated motors,
    which the core's speed loop drives.  ``close()`` raises :class:`FirmwareCrashed` when the
    program did not survive (under the sanitizers any undefined behaviour ends it).
    """

    def __init__(
        self,
        sensors: Callable[[], SensorValues] = SensorValues,
        on_wheels: Callable[[int, int], None] = lambda left, right: None,
        *,
        report_period: float = 0.02,
        firmware_version: tuple[int, int, int] = (1, 0, 0),
        protocol_version: int = PROTOCOL_VERSION,
        link_path: str | None = None,
        external_encoders: bool = True,
        max_wheel_mm_s: int | None = None,
        binary: str | Path | None = None,
    ) -> None:
        self._sensors, self._on_wheels = sensors, on_wheels
        self.report_period = report_period
        self.firmware_version, self.protocol_version = firmware_version, protocol_version
        self.link_path = link_path
        self.external_encoders = external_encoders
        self.max_wheel_mm_s = max_wheel_mm_s
        self.binary = Path(binary) if binary is not None else None
        self.watchdog = 0.3  # the firmware's deadman, fixed by the protocol
        self.wheels = (0, 0)
        #: (time.monotonic() at the MCU, left, right) for every applied wheel speed
        self.wheel_log: deque[tuple[float, int, int]] = deque(maxlen=100_000)
        #: when each WHEELS frame arrived (also the lost ones), and each deadman trip
        self.wheels_arrivals: deque[float] = deque(maxlen=100_000)
        self.trip_log: deque[float] = deque(maxlen=1000)
        self.hellos_rx = self.watchdog_trips = 0
        self._silent = False
        self._proc: subprocess.Popen[str] | None = None
        self._stderr = tempfile.TemporaryFile(mode="w+")  # noqa: SIM115  # lives as long as the program
        self._write_lock = threading.Lock()
        self._pty_path = ""
        self._plugged = threading.Event()
        self._stats: queue.Queue[dict[str, int]] = queue.Queue()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._sent: tuple[object, ...] | None = None

    @property
    def path(self) -> str:
        """The device path the host should open (the symlink when ``link_path`` is set)."""
        return self.link_path or self._pty_path

    @property
    def silent(self) -> bool:
        """While True nothing is transmitted (a cut TX line); commands still arrive."""
        return self._silent

    @silent.setter
    def silent(self, on: bool) -> None:
        self._silent = bool(on)
        self._command(f"silent {int(self._silent)}")

    def start(self) -> FirmwareMcu:
        """Run the program (building it first if needed) and start feeding it."""
        binary = self.binary or resolve()
        cmd = [str(binary), "--report-ms", str(max(1, round(self.report_period * 1000)))]
        cmd += ["--firmware-version", ".".join(map(str, self.firmware_version))]
        cmd += ["--protocol-version", str(self.protocol_version)]
        if self.link_path:
            cmd += ["--link", self.link_path]
        if self.external_encoders:
            cmd.append("--external-encoders")
        if self.max_wheel_mm_s is not None:
            cmd += ["--max-wheel-mm-s", str(int(self.max_wheel_mm_s))]
        self._proc = subprocess.Popen(
            cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self._stderr, text=True, bufsize=1
        )
        for target, name in ((self._read_events, "events"), (self._feed, "sensors")):
            t = threading.Thread(target=target, name=f"firmware-{name}", daemon=True)
            t.start()
            self._threads.append(t)
        if not self._await(self._plugged.is_set):
            with contextlib.suppress(FirmwareCrashed):
                self.close()
            raise FirmwareCrashed(f"{binary} did not open a pty: {self._stderr_tail()}")
        self._feed_once()
        return self

    def close(self) -> None:
        """Stop the program and the threads; FirmwareCrashed if it had died."""
        self._stop.set()
        proc = self._proc
        if proc is None:
            return
        crashed = proc.poll() is not None
        self._command("quit")
        with contextlib.suppress(OSError):
            proc.stdin.close()  # type: ignore[union-attr]
        try:
            proc.wait(timeout=HANG_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        for t in self._threads:
            t.join(timeout=2.0)
        self._proc = None
        if crashed or proc.returncode != 0:
            raise FirmwareCrashed(f"kobot-mcu-sim exited with {proc.returncode}: {self._stderr_tail()}")

    def __enter__(self) -> FirmwareMcu:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def alive(self) -> bool:
        """True while the program runs."""
        return self._proc is not None and self._proc.poll() is None

    # -- what the tests do to the microcontroller -------------------------------------------

    def inject(self, data: bytes) -> None:
        """Send raw bytes (garbage) to the host."""
        if data:
            self._command(f"inject {data.hex()}")

    def inject_corrupt(self, msg: Message | None = None) -> None:
        """Send one frame whose CRC cannot match (one CRC byte flipped)."""
        payload = bytearray(cobs_decode(encode(msg or Heartbeat(), 0xFFFF)[:-1]) or b"")
        payload[-1] ^= 0x01
        self.inject(cobs_encode(bytes(payload)) + b"\x00")

    def send(self, msg: Message) -> None:
        """An Error: the board reports a fault, which the core sends as that ERROR."""
        if not isinstance(msg, Error):
            raise TypeError("the firmware sends only what its own logic decides; an Error can be raised")
        self._command(f"fault {int(msg.code)} {msg.text}")

    def drop_wheels(self, n: int) -> None:
        """Lose the next ``n`` WHEELS frames from the host on the wire."""
        self._command(f"drop-wheels {int(n)}")

    def reset(self) -> None:
        """Reboot the MCU: motors stopped, sequence numbers, clock and counts from zero."""
        self._command("reset")

    def unplug(self) -> None:
        """Close the pty as a USB unplug would."""
        self._plugged.clear()
        self._command("unplug")

    def plug(self) -> None:
        """Open a fresh pty (and point ``link_path`` at it)."""
        self._plugged.clear()
        self._command("plug")
        if not self._await(self._plugged.is_set):
            raise FirmwareCrashed(f"kobot-mcu-sim did not reopen its pty: {self._stderr_tail()}")

    def stats(self) -> dict[str, int]:
        """The core's counters (frames_rx, crc_errors, ..., watchdog_trips) and max_pass_us.

        ``max_pass_us`` is the longest time between two passes of the program's loop so far: the
        host's scheduling, which bounds how late any deadline (the deadman's) can be noticed.
        """
        while not self._stats.empty():
            self._stats.get_nowait()
        self._command("stats")
        if not self._await(lambda: not self._stats.empty()):
            raise FirmwareCrashed(f"kobot-mcu-sim did not report its counters: {self._stderr_tail()}")
        return self._stats.get_nowait()

    def _await(self, ready: Callable[[], bool]) -> bool:
        """Wait for ``ready()`` while the program runs (up to HANG_S); False if it never was."""
        deadline = time.monotonic() + HANG_S
        while not ready():
            if not self.alive() or time.monotonic() > deadline:
                return ready()
            time.sleep(0.002)
        return True

    # -- the threads ----------------------------------------------------------------------

    def _command(self, line: str) -> None:
        proc = self._proc
        if proc is None or proc.stdin is None:
            return
        with self._write_lock, contextlib.suppress(OSError, ValueError):
            proc.stdin.write(line.replace("\n", " ") + "\n")
            proc.stdin.flush()

    def _read_events(self) -> None:
        proc = self._proc
        assert proc is not None and proc.stdout is not None
        for line in proc.stdout:
            what, _, rest = line.strip().partition(" ")
            if what == "pty":
                self._pty_path = rest
                self._plugged.set()
            elif what == "wheels":
                t, left, right = rest.split()
                wheels = (int(left), int(right))
                self.wheels = wheels
                self.wheel_log.append((float(t), *wheels))
                self._on_wheels(*wheels)
            elif what in ("applied", "lost"):
                self.wheels_arrivals.append(float(rest))
            elif what == "trip":
                self.watchdog_trips += 1
                self.trip_log.append(float(rest))
            elif what == "hello":
                self.hellos_rx += 1
            elif what == "stats":
                self._stats.put({k: int(v) for k, v in (kv.split("=") for kv in rest.split())})

    def _feed(self) -> None:
        every = max(0.001, self.report_period / 2)
        while not self._stop.wait(every):
            self._feed_once()

    def _feed_once(self) -> None:
        v = self._sensors()
        if v == self._sent:
            return
        self._sent = v
        rab = " ".join(f"{int(r.kind)} {r.range_mm}" for r in v.rab)
        self._command(f"sensors {' '.join(str(f) for f in v.floor)} {rab}")
        if self.external_encoders:
            self._command(f"encoders {v.encoder_left} {v.encoder_right}")

    def _stderr_tail(self) -> str:
        self._stderr.seek(0)
        text = self._stderr.read().strip()
        return " | ".join(text.splitlines()[-6:]) or "no output"
