"""Real faults for the tests: a disk that fills up under a running process, a backend that lies.

:class:`FullDisk` makes every write under a directory fail and then succeed again while a
process runs.  As root it mounts a small tmpfs on the directory and fills it with a filler
file (writes fail with ENOSPC, as on a full SD card); otherwise it lowers the writing
process's RLIMIT_FSIZE to 0 with prlimit (writes fail with EFBIG; ``KOBOT_TEST_FULL_DISK=rlimit``
picks this way as root too).  Either way the process under test is the real agent and its
writes really fail.

``open_lying_sim`` is a backend factory for an agent subprocess (see :data:`LYING_AGENT`):
the real sim backend, with NaN and infinity injected into some frames, and a check in
the controller that no such value ever reaches it.
"""

from __future__ import annotations

import contextlib
import errno
import math
import os
import resource
import subprocess
from pathlib import Path
from typing import Any

from hal.frames import Kind, LandmarkSighting, Pose, ProximityReading, SensorFrame


class FullDisk:
    """A directory whose disk can be made full (:meth:`fill`) and free again (:meth:`clear`)."""

    def __init__(self, directory: Path, size: str = "2m") -> None:
        self.directory = Path(directory)
        self.size = size
        self.mode = ""
        self.pid: int | None = None
        self._filler = self.directory / ".filler"

    def __enter__(self) -> FullDisk:
        self.directory.mkdir(parents=True, exist_ok=True)
        forced = os.environ.get("KOBOT_TEST_FULL_DISK")  # "rlimit" tries the non-root way as root
        mounted = forced != "rlimit" and os.geteuid() == 0 and self._mount()
        self.mode = "tmpfs" if mounted else "rlimit"
        return self

    def _mount(self) -> bool:
        """A tmpfs on the directory; False where that cannot be (no mount(8), as in a minimal
        root, or no permission), and the rlimit way is taken instead."""
        options = f"size={self.size},mode=0700"
        try:
            done = subprocess.run(
                ["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(self.directory)], capture_output=True
            )
        except OSError:
            return False
        return done.returncode == 0

    def __exit__(self, *exc: object) -> None:
        if self.mode == "tmpfs":
            subprocess.run(["umount", "-l", str(self.directory)], capture_output=True)

    def watch(self, pid: int) -> None:
        """The process whose writes fail (needed for the rlimit mode)."""
        self.pid = pid

    def fill(self) -> None:
        """From now on nothing more fits."""
        if self.mode == "tmpfs":
            fd = os.open(self._filler, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o600)
            try:
                for size in (1 << 20, 1 << 12, 1):  # down to the last byte of the last page
                    block = b"\0" * size
                    with contextlib.suppress(OSError):
                        while True:
                            os.write(fd, block)
            finally:
                os.close(fd)
            probe = self.directory / ".probe"
            try:
                probe.write_bytes(b"x")
            except OSError as e:
                assert e.errno == errno.ENOSPC, e
            else:
                raise AssertionError("the tmpfs is not full")
        else:
            assert self.pid is not None, "watch(pid) first"
            _, hard = resource.prlimit(self.pid, resource.RLIMIT_FSIZE)
            resource.prlimit(self.pid, resource.RLIMIT_FSIZE, (0, hard))

    def clear(self) -> None:
        """Room again."""
        if self.mode == "tmpfs":
            self._filler.unlink(missing_ok=True)
            (self.directory / ".probe").unlink(missing_ok=True)
        else:
            assert self.pid is not None
            _, hard = resource.prlimit(self.pid, resource.RLIMIT_FSIZE)
            resource.prlimit(self.pid, resource.RLIMIT_FSIZE, (hard, hard))


# -- a backend that lies --------------------------------------------------------------------

#: run as ``python -c LYING_AGENT ARGS...``: kobot-agent whose ``sim`` backend injects NaN and
#: infinity, and whose controller fails the tick (exit 1) if a non-finite value reaches it
LYING_AGENT = """
import sys
sys.path.insert(0, sys.argv.pop(1))
from hal import registry
import faultkit
registry.BACKENDS["sim"] = "faultkit:open_lying_sim"
faultkit.check_controller_inputs()
from kobot_agent.cli import main
sys.exit(main(sys.argv[1:]))
"""


class LyingBackend:
    """The real sim backend; every third frame carries NaN/inf in sightings, proximity and odometry."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.reads = 0

    def read(self) -> SensorFrame:
        frame = self.inner.read()
        self.reads += 1
        if self.reads % 3:
            return frame
        nan, inf = math.nan, math.inf
        proximity = (
            ProximityReading(Kind.ROBOT, nan),
            ProximityReading(Kind.OBSTACLE, inf),
            *frame.proximity[2:],
        )
        landmarks = (*frame.landmarks, LandmarkSighting(0, nan, 0.1, 0.0), LandmarkSighting(1, 1.0, inf, 0.0))
        odometry = (
            Pose(nan, frame.odometry.y, frame.odometry.theta) if self.reads % 9 == 0 else frame.odometry
        )
        return frame._replace(proximity=proximity, landmarks=landmarks, odometry=odometry)

    def drive(self, command: Any) -> None:
        self.inner.drive(command)

    def stop(self) -> None:
        self.inner.stop()

    def close(self) -> None:
        self.inner.close()


def open_lying_sim(settings: Any, **kwargs: Any) -> LyingBackend:
    from sim_hal.backend import open_backend

    return LyingBackend(open_backend(settings, **kwargs))


def check_controller_inputs() -> None:
    """Make the controller raise (failing the tick) on any non-finite number in its frame."""
    from kobot_agent.controller import Controller

    step = Controller.step

    def checked(self: Any, frame: SensorFrame, now: float, rng: Any) -> Any:
        numbers = [frame.t, frame.intensity, *frame.floor_raw, *frame.odometry]
        numbers += [r.range_m for r in frame.proximity if r.kind != Kind.NONE]
        numbers += [v for s in frame.landmarks for v in (s.range_m, s.bearing_rad, s.yaw_rad)]
        if not all(math.isfinite(v) for v in numbers):
            raise AssertionError(f"a non-finite value reached the controller: {frame}")
        return step(self, frame, now, rng)

    Controller.step = checked  # type: ignore[method-assign]
