"""The HAL's finite check (hal/finite.py): whatever a backend reads, only finite numbers leave."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from hal.backend import BackendFault, backend_status
from hal.commands import STOP, MotionCommand
from hal.finite import FiniteGuard, guard
from hal.frames import CLEAR, NOTHING, Kind, LandmarkSighting, Pose, ProximityReading, SensorFrame
from hal.registry import open_backend

NAN, INF = math.nan, math.inf
GOOD = SensorFrame(
    1.0,
    (10.0, 20.0, 30.0, 40.0),
    25.0,
    (ProximityReading(Kind.ROBOT, 0.05), *CLEAR[1:]),
    (LandmarkSighting(3, 0.8, 0.1, 3.0),),
    Pose(0.5, 0.2, 0.1),
)


class Scripted:
    """A backend that reads the frames it is given and records what it is told to drive."""

    def __init__(self, *frames: SensorFrame) -> None:
        self.frames = list(frames)
        self.driven: list[MotionCommand] = []

    def read(self) -> SensorFrame:
        return self.frames.pop(0)

    def drive(self, command: MotionCommand) -> None:
        self.driven.append(command)

    def stop(self) -> None:
        pass

    def close(self) -> None:
        pass


def finite(frame: SensorFrame) -> bool:
    numbers = [frame.t, frame.intensity, *frame.floor_raw, *frame.odometry]
    numbers += [r.range_m for r in frame.proximity if r.kind != Kind.NONE]
    numbers += [v for s in frame.landmarks for v in s[1:]]
    return all(math.isfinite(v) for v in numbers)


def test_a_clean_frame_passes_untouched():
    g = guard(Scripted(GOOD))
    assert g.read() is GOOD and g.nonfinite_dropped == 0


def test_every_kind_of_non_finite_value_is_dropped_and_counted(caplog):
    lying = GOOD._replace(
        t=2.0,
        floor_raw=(NAN, 1.0, 1.0, 1.0),
        intensity=NAN,
        proximity=(ProximityReading(Kind.ROBOT, NAN), ProximityReading(Kind.OBSTACLE, INF), *CLEAR[2:]),
        landmarks=(
            LandmarkSighting(1, NAN, 0.0, 0.0),
            LandmarkSighting(2, 1.0, 0.0, -INF),
            GOOD.landmarks[0],
        ),
        odometry=Pose(0.6, NAN, 0.1),
    )
    g = guard(Scripted(GOOD, lying, lying))
    g.read()
    out = g.read()
    assert finite(out)
    assert out.landmarks == GOOD.landmarks  # the good sighting stays, the two bad ones are gone
    assert out.proximity[:2] == (NOTHING, NOTHING)
    assert out.odometry == GOOD.odometry and out.floor_raw == GOOD.floor_raw and out.intensity == 25.0
    g.read()
    assert g.dropped == {"landmark": 4, "proximity": 4, "odometry": 2, "floor": 2, "command": 0}
    status = g.status()
    assert status["nonfinite_dropped"] == 12 and status["nonfinite_by_kind"]["landmark"] == 4
    assert len([r for r in caplog.records if "non-finite" in r.getMessage()]) == 4  # once per kind


def test_a_non_finite_command_never_reaches_the_motors():
    inner = Scripted()
    g = guard(inner)
    g.drive(MotionCommand(NAN, 0.0))
    g.drive(MotionCommand(0.1, INF))
    g.drive(MotionCommand(0.1, 0.2))
    assert inner.driven == [STOP, STOP, MotionCommand(0.1, 0.2)] and g.dropped["command"] == 2
    g.drive(MotionCommand(0.1, 0.0, NAN))
    assert inner.driven[-1] == STOP and g.dropped["command"] == 3


def test_an_open_ended_drive_promise_reaches_the_motors():
    # LBA's trips are open-ended (docs/model.md §6): the drive's promise has hold_until = +inf.
    # It is a promise, not a motor value; refusing it stopped every learned trip on the agent.
    inner = Scripted()
    g = guard(inner)
    command = MotionCommand(0.14, 0.0, INF, 0b111)
    g.drive(command)
    assert inner.driven == [command] and g.dropped["command"] == 0


def test_lba_trips_through_the_real_agent_drive_the_robot(tmp_path: Path) -> None:
    """The same through ``kobot-agent --hal sim``: the guard once turned every learned trip into STOP."""
    argv = [sys.executable, "-m", "kobot_agent.cli", "--hal", "sim", "--set", "controller.method=lba"]
    argv += ["--set", f"state.dir={tmp_path}", "--duration", "3600", "--speed", "max"]
    p = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and "non-finite" not in p.stderr, p.stderr[-3000:]
    learned = json.loads((tmp_path / "state.json").read_text())["payload"]
    assert learned["epoch"] > 0 and learned["lba_vectors"], learned  # trips were taken


def test_a_non_finite_frame_time_is_a_backend_fault():
    with pytest.raises(BackendFault, match="frame time"):
        guard(Scripted(GOOD._replace(t=NAN))).read()


def test_the_registry_guards_every_backend_and_the_guard_is_transparent():
    backend = open_backend("sim", {"robots": 2})
    try:
        assert isinstance(backend, FiniteGuard) and guard(backend) is backend
        assert finite(backend.read())
        assert backend.swarm is backend.backend.swarm  # the backend's own attributes
        assert "swarm_nas" in backend.diagnostics()
        assert backend_status(backend) == {"nonfinite_dropped": 0, "nonfinite_by_kind": backend.dropped}
    finally:
        backend.close()


def test_backend_status_is_empty_without_one_and_never_raises():
    class Broken(Scripted):
        def status(self) -> dict:
            raise RuntimeError("bus gone")

    assert backend_status(Scripted()) == {}
    assert "bus gone" in backend_status(Broken())["status_error"]
