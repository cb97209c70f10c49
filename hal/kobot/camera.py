"""Camera sources and the landmark camera: frames in, timestamped sightings out.

Every source has one small interface: ``read()`` returns ``(capture_time, gray)`` — the
capture time on ``time.monotonic()``'s clock (or the source's own ``clock``), the frame a uint8
HxW array — or None when no frame came (end of a replay, a failed grab); ``close()`` releases
the device.

:class:`LandmarkCamera` runs capture and detection on a daemon thread, so the control tick
never waits for the camera: it takes the latest sightings with their capture time, and
sightings older than ``max_age_s`` are not handed out at all.

cv2 and picamera2 are imported only when a source that needs them is built.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import NamedTuple, Protocol

import numpy as np

from hal.frames import LandmarkSighting

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = frozenset({".png", ".jpg", ".jpeg", ".bmp", ".pgm", ".ppm", ".tif", ".tiff"})
VIDEO_SUFFIXES = frozenset({".avi", ".mp4", ".mkv", ".mov", ".h264", ".mjpeg", ".mjpg"})


class FrameSource(Protocol):
    """Anything that yields grayscale frames with their capture time.

    Capture times are ``time.monotonic()`` unless the source names another clock as its
    ``clock`` attribute (the HIL's rendered camera: simulated time), which the backend's
    :class:`LandmarkCamera` then judges their age by.
    """

    def read(self) -> tuple[float, np.ndarray] | None: ...

    def close(self) -> None: ...


def _to_gray(cv2, frame: np.ndarray) -> np.ndarray:
    if frame.ndim == 2:
        return frame
    if frame.shape[2] == 4:
        return cv2.cvtColor(frame, cv2.COLOR_BGRA2GRAY)
    return cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)


class Picamera2Source:
    """The Pi camera through picamera2 (libcamera; ``cv2.VideoCapture`` cannot reach it).

    Grayscale is the Y plane of a small YUV420 stream: no colour conversion on the Pi.
    ``raw_size`` picks the sensor mode; the Pi camera v2's (1640, 1232) is its full field of
    view, binned 2x2, so the 62.2 deg of the calibration holds; None lets libcamera choose
    (which, for small streams, may be a cropped mode).  The capture time is the frame's
    ``SensorTimestamp`` (CLOCK_MONOTONIC, like ``time.monotonic()``) when it is plausible.
    """

    def __init__(
        self,
        size: tuple[int, int] = (320, 240),
        fps: float | None = 30.0,
        raw_size: tuple[int, int] | None = (1640, 1232),
        camera_num: int = 0,
    ) -> None:
        from picamera2 import Picamera2

        self.width, self.height = int(size[0]), int(size[1])
        self._cam = Picamera2(camera_num)
        kwargs: dict = {"main": {"size": (self.width, self.height), "format": "YUV420"}, "buffer_count": 4}
        if raw_size is not None:
            kwargs["raw"] = {"size": tuple(raw_size)}
        if fps:
            kwargs["controls"] = {"FrameRate": float(fps)}
        self._cam.configure(self._cam.create_video_configuration(**kwargs))
        self._cam.start()

    def read(self) -> tuple[float, np.ndarray] | None:
        """The next frame's Y plane (copied: the buffer goes back to the camera)."""
        request = self._cam.capture_request()
        try:
            yuv = request.make_array("main")
            stamp = request.get_metadata().get("SensorTimestamp")
        finally:
            request.release()
        now = time.monotonic()
        t = now if stamp is None else stamp * 1e-9
        if not now - 1.0 <= t <= now:
            t = now
        return t, np.ascontiguousarray(yuv[: self.height, : self.width])

    def close(self) -> None:
        try:
            self._cam.stop()
        finally:
            self._cam.close()


class VideoCaptureSource:
    """OpenCV ``VideoCapture``: a V4L2 device index or path, a USB camera, a GStreamer pipeline.

    A string containing ``!`` is taken for a GStreamer pipeline (it should end in appsink).
    The capture time is taken when ``grab()`` returns.
    """

    def __init__(
        self, source: int | str, size: tuple[int, int] | None = None, fps: float | None = None
    ) -> None:
        import cv2

        self._cv2 = cv2
        if isinstance(source, str) and "!" in source:
            self._cap = cv2.VideoCapture(source, cv2.CAP_GSTREAMER)
        else:
            self._cap = cv2.VideoCapture(source)
        if not self._cap.isOpened():
            raise OSError(f"cannot open video source {source!r}")
        if size is not None:
            self._cap.set(cv2.CAP_PROP_FRAME_WIDTH, int(size[0]))
            self._cap.set(cv2.CAP_PROP_FRAME_HEIGHT, int(size[1]))
        if fps:
            self._cap.set(cv2.CAP_PROP_FPS, float(fps))

    def read(self) -> tuple[float, np.ndarray] | None:
        if not self._cap.grab():
            return None
        t = time.monotonic()
        ok, frame = self._cap.retrieve()
        return (t, _to_gray(self._cv2, frame)) if ok and frame is not None else None

    def close(self) -> None:
        self._cap.release()


class ReplaySource:
    """Recorded frames: an image folder (files in sorted name order) or a video file.

    ``loop`` starts over at the end; without it the source ends: ``read()`` returns None from
    then on, ``ended`` turns True and one warning says so (a replay that silently stopped
    would look like a robot that sees no landmarks).  ``loops`` counts the restarts and
    ``frames`` the frames delivered.  ``fps`` paces the reads like a live camera (None: as
    fast as they are asked for).  Each frame is stamped when it is read.
    """

    def __init__(self, path: str | Path, loop: bool = False, fps: float | None = None) -> None:
        import cv2

        self._cv2 = cv2
        self.path = Path(path)
        self.loop = loop
        self.ended = False
        self.loops = 0
        self.frames = 0
        self._period = 1.0 / fps if fps else 0.0
        self._next_due = 0.0
        self._files: list[Path] = []
        self._index = 0
        self._cap = None
        if self.path.is_dir():
            self._files = sorted(p for p in self.path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
            if not self._files:
                raise FileNotFoundError(f"no images in {self.path}")
        elif self.path.is_file():
            self._cap = cv2.VideoCapture(str(self.path))
            if not self._cap.isOpened():
                raise OSError(f"cannot open video {self.path}")
        else:
            raise FileNotFoundError(self.path)

    def read(self) -> tuple[float, np.ndarray] | None:
        if self.ended:
            return None
        frame = self._next_frame()
        if frame is None:
            self.ended = True
            log.warning(
                "replay camera: end of %s after %d frames (loop off): no more frames, no landmarks",
                self.path,
                self.frames,
            )
            return None
        self.frames += 1
        if self._period:
            now = time.monotonic()
            if self._next_due > now:
                time.sleep(self._next_due - now)
            self._next_due = max(now, self._next_due) + self._period
        return time.monotonic(), frame

    def _next_frame(self) -> np.ndarray | None:
        cv2 = self._cv2
        if self._cap is None:
            if self._index >= len(self._files):
                if not self.loop:
                    return None
                self._restarted()
                self._index = 0
            path = self._files[self._index]
            self._index += 1
            frame = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
            if frame is None:
                raise OSError(f"cannot read image {path}")
            return frame
        ok, frame = self._cap.read()
        if not ok and self.loop and self.frames > 0:
            self._restarted()
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
            ok, frame = self._cap.read()
        return _to_gray(cv2, frame) if ok and frame is not None else None

    def _restarted(self) -> None:
        self.loops += 1
        if self.loops == 1:
            log.info("replay camera: end of %s after %d frames, looping", self.path, self.frames)

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()


def open_source(
    spec: str | int, size: tuple[int, int] = (320, 240), fps: float | None = 30.0, loop: bool = False
) -> FrameSource:
    """A source from a config string.

    ``"picamera2"``; ``"auto"`` (picamera2 if importable, else device 0); a device index
    (``0`` or ``"0"``); an image folder or a video file (replayed, paced at ``fps``); anything
    else (``/dev/video0``, a GStreamer pipeline) goes to ``VideoCapture``.
    """
    if isinstance(spec, int) or (isinstance(spec, str) and spec.isdigit()):
        return VideoCaptureSource(int(spec), size, fps)
    if spec in ("picamera2", "auto"):
        try:
            return Picamera2Source(size, fps)
        except ImportError:
            if spec == "picamera2":
                raise
            return VideoCaptureSource(0, size, fps)
    path = Path(spec)
    if path.is_dir() or (path.is_file() and path.suffix.lower() in VIDEO_SUFFIXES):
        return ReplaySource(path, loop=loop, fps=fps)
    return VideoCaptureSource(spec, size, fps)


class Detections(NamedTuple):
    """The sightings of one frame and when that frame was captured (monotonic seconds)."""

    capture_time: float
    sightings: tuple[LandmarkSighting, ...]


class _Detector(Protocol):
    def detect(self, gray: np.ndarray) -> Sequence[LandmarkSighting]: ...


class LandmarkCamera:
    """Capture and detection on a daemon thread; the tick reads the latest fresh result.

    ``latest()`` returns the newest frame's :class:`Detections`, or None when there is none
    younger than ``max_age_s`` (the camera stalled or has not started): the caller must not
    act on old sightings, as the robot has moved since.  Counters: ``frames`` read,
    ``detections`` (sightings summed over frames), ``errors`` (exceptions in the loop);
    ``source_ended`` tells that a replay has run out.
    ``clock`` must be the source's clock (``time.monotonic`` or its ``clock``, see FrameSource).
    """

    def __init__(
        self,
        source: FrameSource,
        detector: _Detector,
        max_age_s: float = 0.5,
        clock: Callable[[], float] = time.monotonic,
        idle_s: float = 0.01,
    ) -> None:
        self.source = source
        self.detector = detector
        self.max_age_s = float(max_age_s)
        self.clock = clock
        self.idle_s = float(idle_s)
        self.frames = 0
        self.detections = 0
        self.errors = 0
        self._latest: Detections | None = None  # replaced whole, so readers need no lock
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._closed = False
        self._close_lock = threading.Lock()

    def start(self) -> LandmarkCamera:
        """Start the capture thread (once)."""
        if self._thread is not None or self._stop.is_set():
            raise RuntimeError("a LandmarkCamera can be started once")
        self._thread = threading.Thread(target=self._run, name="landmark-camera", daemon=True)
        self._thread.start()
        return self

    def latest(self, now: float | None = None) -> Detections | None:
        """The newest frame's sightings, if it was captured within ``max_age_s`` of ``now``."""
        result = self._latest
        if result is None:
            return None
        now = self.clock() if now is None else now
        return result if now - result.capture_time <= self.max_age_s else None

    def sightings(self, now: float | None = None) -> tuple[LandmarkSighting, ...]:
        """The fresh sightings only (empty when stale): what a sensor frame carries."""
        result = self.latest(now)
        return () if result is None else result.sightings

    @property
    def source_ended(self) -> bool:
        """True once a replay source has reached its end (live sources never end)."""
        return bool(getattr(self.source, "ended", False))

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def stop(self, timeout: float = 2.0) -> None:
        """Stop the thread and close the source; safe to call more than once.

        The thread closes the source itself on its way out; if it is stuck in a read for
        longer than ``timeout`` it does so when that read returns.
        """
        self._stop.set()
        thread = self._thread
        if thread is None:
            self._close_source()
            return
        thread.join(timeout)
        if thread.is_alive():
            log.warning("landmark camera thread still in a read after %.1f s", timeout)

    def __enter__(self) -> LandmarkCamera:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                try:
                    got = self.source.read()
                    if got is None:
                        self._stop.wait(self.idle_s)
                        continue
                    t, gray = got
                    sightings = tuple(self.detector.detect(gray))
                except Exception:  # a camera glitch must not end landmark sensing
                    self.errors += 1
                    if self.errors == 1 or self.errors % 100 == 0:
                        log.exception("landmark camera: error #%d", self.errors)
                    self._stop.wait(self.idle_s)
                    continue
                self.frames += 1
                self.detections += len(sightings)
                self._latest = Detections(t, sightings)
        finally:
            self._close_source()

    def _close_source(self) -> None:
        with self._close_lock:
            if self._closed:
                return
            self._closed = True
        try:
            self.source.close()
        except Exception:
            log.exception("landmark camera: closing the source failed")
