"""The backend protocol: the four calls the runtime makes on any robot's hardware."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from hal.commands import MotionCommand
from hal.frames import SensorFrame


@runtime_checkable
class Backend(Protocol):
    """A robot's hardware, real or simulated.

    ``read`` returns the latest sensor frame (its ``t`` is on the backend's
    clock); ``drive`` applies a command for one tick; ``stop`` halts the motors
    at once and must be safe to call at any time, also after an error;
    ``close`` releases the hardware.
    """

    def read(self) -> SensorFrame: ...

    def drive(self, command: MotionCommand) -> None: ...

    def stop(self) -> None: ...

    def close(self) -> None: ...


class BackendFault(RuntimeError):
    """The hardware cannot be trusted any more (stale sensors, lost link, ...)."""
