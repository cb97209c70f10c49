"""A run as an animation: GIF (Pillow) or MP4 (the ``ffmpeg`` program), frames by sim_hal/snapshot.py.

Frames are drawn (matplotlib) after the run from recorded samples (sim_hal/record.py), so an
animated run is the same run as any other.  Each frame shows the arena in metres, the cue where
it was, the landmarks with ids, the robots with heading and behaviour-state colour, and a title
naming the run (method, scenario, seed), the time and the NAS.

- :func:`animation_problem`: what stops an animation from being written (file name, Pillow,
  ffmpeg), as one line, so a command line can refuse before the run;
- :func:`write_animation`: the frames, written to a ``.gif`` or ``.mp4`` file.
"""

from __future__ import annotations

import importlib
import os
import shutil
import subprocess
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from sim_hal.record import Sample
from sim_hal.snapshot import Painter
from sim_hal.world import World

FORMATS = (".gif", ".mp4")
#: the most frames a file may hold: a GIF's are all in memory while Pillow writes it
MAX_FRAMES = {".gif": 1000, ".mp4": 100000}
#: a frame's longest side (px) by default: the arena at most this big, at most 120 px per m
DEFAULT_SIDE_PX = 600
MATPLOTLIB_FIX = "pip install 'kobot-agent[plot]'"
PILLOW_FIX = "pip install 'kobot-agent[plot]' (or pip install pillow)"
FFMPEG_FIX = "sudo apt install ffmpeg (macOS: brew install ffmpeg), or write a .gif"


class AnimationError(RuntimeError):
    """The animation could not be written (the encoder failed); the message is one line."""


def default_scale(world: World) -> float:
    """Pixels per metre for frames whose arena's longest side is at most :data:`DEFAULT_SIDE_PX`."""
    return min(120.0, DEFAULT_SIDE_PX / max(world.width, world.height))


def animation_problem(path: str | os.PathLike[str]) -> str | None:
    """None when ``path`` can be written as an animation here; else one line (``path: why``) with the fix."""
    suffix = Path(path).suffix.lower()
    if suffix not in FORMATS:
        return f"{path}: expected a .gif or .mp4 file name"
    if suffix == ".gif":
        try:
            importlib.import_module("PIL.Image")
        except ImportError:
            return f"{path}: Pillow (PIL) is not installed (a .gif animation needs it): {PILLOW_FIX}"
    elif shutil.which("ffmpeg") is None:
        return f"{path}: ffmpeg is not on PATH (an .mp4 animation needs it): {FFMPEG_FIX}"
    try:
        importlib.import_module("matplotlib")
    except ImportError:
        return f"{path}: matplotlib is not installed (an animation's frames need it): {MATPLOTLIB_FIX}"
    return None


def write_animation(
    path: str | os.PathLike[str],
    world: World,
    samples: Sequence[Sample],
    fps: float = 10.0,
    scale: float | None = None,
    label: str = "",
) -> int:
    """Write ``samples`` as frames (``fps`` a second) to a .gif or .mp4 ``path``; the frame count.

    The file appears whole or not at all (written beside it, then renamed).  ``scale`` is in
    px per m (:func:`default_scale` when None); ``label`` heads each frame's title
    (:func:`sim_hal.snapshot.run_label`: method, scenario, seed).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    problem = animation_problem(path)
    if problem is not None:
        raise AnimationError(problem)
    if not samples:
        raise AnimationError(f"{path}: no frames to write")
    painter = Painter(world, default_scale(world) if scale is None else scale, label)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent or ".")
    os.close(fd)
    try:
        if suffix == ".gif":
            _write_gif(tmp, painter, samples, fps)
        else:
            _write_mp4(tmp, painter, samples, fps)
        os.chmod(tmp, 0o666 & ~_umask())  # as open() would have made it, not mkstemp's 0600
        os.replace(tmp, path)
    except (AnimationError, OSError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise AnimationError(f"{path}: {reason}") from exc
    finally:
        painter.close()
        if os.path.exists(tmp):
            os.unlink(tmp)
    return len(samples)


def _write_gif(path: str, painter: Painter, samples: Sequence[Sample], fps: float) -> None:
    from PIL import Image

    frames = [
        Image.fromarray(painter.draw(s)).quantize(colors=255, method=Image.Quantize.MEDIANCUT)
        for s in samples
    ]
    duration = max(round(1000.0 / fps), 10)
    frames[0].save(path, format="GIF", save_all=True, append_images=frames[1:], duration=duration, loop=0)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _write_mp4(path: str, painter: Painter, samples: Sequence[Sample], fps: float) -> None:
    h, w = painter.shape[:2]
    even_h, even_w = h + h % 2, w + w % 2  # the yuv420p pixel format needs even sides
    command = [
        "ffmpeg", "-hide_banner", "-loglevel", "error", "-y",
        "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{even_w}x{even_h}", "-r", f"{fps:g}", "-i", "-",
        "-pix_fmt", "yuv420p", "-f", "mp4", path,
    ]  # fmt: skip
    frame = np.empty((even_h, even_w, 3), np.uint8)
    frame[:] = 255  # the padding, if any, white as the figure
    with subprocess.Popen(command, stdin=subprocess.PIPE, stderr=subprocess.PIPE) as proc:
        assert proc.stdin is not None and proc.stderr is not None
        try:
            for s in samples:
                frame[:h, :w] = painter.draw(s)
                proc.stdin.write(frame.tobytes())
            proc.stdin.close()
        except BrokenPipeError:
            pass
        err = proc.stderr.read().decode(errors="replace").strip()
        code = proc.wait()
    if code != 0:
        last = err.splitlines()[-1] if err else f"exit status {code}"
        raise AnimationError(f"ffmpeg failed: {last}")
