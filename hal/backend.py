"""The backend protocol: the four calls the runtime makes on any robot's hardware."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

from hal.commands import MotionCommand
from hal.frames import SensorFrame


@runtime_checkable
class Backend(Protocol):
    """A robot's hardware, real or simulated.

    ``read`` returns the latest sensor frame (its ``t`` is on the backend's
    clock); ``drive`` applies a command for one tick; ``stop`` halts the motors
    at once and must be safe to call at any time, also after an error;
    ``close`` releases the hardware.

    Optionally a backend has ``status() -> dict``: its health in plain JSON values
    (fault counts and the like), shown under ``hal`` in the agent's STATUS reply.
    It is not part of the protocol's required calls: read it with :func:`backend_status`.
    """

    def read(self) -> SensorFrame: ...

    def drive(self, command: MotionCommand) -> None: ...

    def stop(self) -> None: ...

    def close(self) -> None: ...


class BackendFault(RuntimeError):
    """The hardware cannot be trusted any more (stale sensors, lost link, ...)."""


def backend_status(backend: Any) -> dict[str, Any]:
    """``backend.status()``, or ``{}`` when it has none; never raises (a report must not fail)."""
    status = getattr(backend, "status", None)
    if status is None:
        return {}
    try:
        report = status()
    except Exception as exc:  # a broken report must not take STATUS down with it
        return {"status_error": f"{type(exc).__name__}: {exc}"[:200]}
    return dict(report) if isinstance(report, dict) else {}
