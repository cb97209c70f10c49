"""Reading an input file: the one way the project reads a file someone else may have put there.

Config, scenario and inventory files (:func:`hal.config.read_yaml_file`), learning-state files,
the fleet key and the link client's counter file are all read through here.  What is not a
regular file (a FIFO, a device such as ``/dev/zero``, a socket, a directory, or a symlink to
one) is refused before it is opened, so nothing blocks on a FIFO or reads a device forever;
the file is opened non-blocking and checked again (it may have been swapped in between); and
the read is bounded, so a file larger than its limit is refused instead of filling memory.
Every refusal is an :class:`InputFileError`, an :class:`OSError` whose ``strerror`` is the
one-line reason, so the callers' existing ``except OSError`` handlers report it.
"""

from __future__ import annotations

import errno
import os
import stat

_KINDS = (
    (stat.S_ISDIR, "a directory"),
    (stat.S_ISFIFO, "a FIFO"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)
_CHUNK = 1 << 16


class InputFileError(OSError):
    """An input file that is not a regular file, or larger than its limit (``strerror`` says which).

    ``kind`` is what the file is when it is not a regular file (``a FIFO``, ...), else None.
    """

    kind: str | None = None


def kind_of(mode: int) -> str:
    """What a non-regular file is, for a message: ``a FIFO``, ``a character device``, ..."""
    return next((name for test, name in _KINDS if test(mode)), "not a regular file")


def _check_regular(mode: int) -> None:
    if not stat.S_ISREG(mode):
        exc = InputFileError(errno.EINVAL, f"{kind_of(mode)}, not a regular file")
        exc.kind = kind_of(mode)
        raise exc


def open_input(path: str | os.PathLike[str]) -> int:
    """A read-only descriptor of the regular file ``path`` (symlinks followed); the caller closes it.

    Refused with :class:`InputFileError` when it is anything else, before it is opened (opening a
    FIFO would block, opening a serial device may reset the board behind it); other problems are
    the OSError of ``stat`` or ``open``.
    """
    _check_regular(os.stat(path).st_mode)
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY | os.O_CLOEXEC)
    try:
        _check_regular(os.fstat(fd).st_mode)  # swapped for something else since the stat
    except BaseException:
        os.close(fd)
        raise
    return fd


def read_fd(fd: int, max_bytes: int) -> bytes:
    """At most ``max_bytes`` from ``fd``; :class:`InputFileError` if there is more."""
    chunks: list[bytes] = []
    total = 0
    while total <= max_bytes:
        chunk = os.read(fd, min(_CHUNK, max_bytes + 1 - total))
        if not chunk:
            break
        chunks.append(chunk)
        total += len(chunk)
    if total > max_bytes:
        raise InputFileError(errno.EFBIG, f"larger than {_size(max_bytes)}")
    return b"".join(chunks)


def read_input(path: str | os.PathLike[str], max_bytes: int) -> bytes:
    """The content of the regular file ``path``, at most ``max_bytes`` long (else InputFileError)."""
    fd = open_input(path)
    try:
        return read_fd(fd, max_bytes)
    finally:
        os.close(fd)


def _size(n: int) -> str:
    if n >= 1 << 10 and n % (1 << 10) == 0:
        return f"{n >> 10} KiB"
    return f"{n} bytes"
