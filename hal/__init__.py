"""The hardware abstraction layer's vocabulary: frames, sightings, commands, backends."""

from hal.backend import Backend, BackendFault
from hal.commands import STOP, MotionCommand
from hal.frames import (
    CLEAR,
    DARK_FLOOR,
    NO_LANDMARKS,
    NOTHING,
    PROXIMITY_BEARINGS_DEG,
    Kind,
    LandmarkSighting,
    Pose,
    ProximityReading,
    SensorFrame,
)
from hal.registry import BACKENDS, UnknownBackend, open_backend

__all__ = [
    "BACKENDS",
    "CLEAR",
    "DARK_FLOOR",
    "NOTHING",
    "NO_LANDMARKS",
    "PROXIMITY_BEARINGS_DEG",
    "STOP",
    "Backend",
    "BackendFault",
    "Kind",
    "LandmarkSighting",
    "MotionCommand",
    "Pose",
    "ProximityReading",
    "SensorFrame",
    "UnknownBackend",
    "open_backend",
]
