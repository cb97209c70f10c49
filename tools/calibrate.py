"""``kobot-calibrate``: camera intrinsics and floor IR calibration for the kobot backend.

    kobot-calibrate camera IMAGES_DIR [--board chessboard|charuco] [--cols 9 --rows 6]
                    [--square-mm 25] [--marker-mm 18 --dictionary DICT_4X4_50] [--k3]
                    [--out intrinsics.yaml]
    kobot-calibrate ir [--port /dev/ttyACM0] [--baud 115200] [--floor-samples 50]
                    [--bright-samples 50] [--settle-s 0.3] [--non-interactive]

``camera``: ``--cols``/``--rows`` count the chessboard's inner corners, or the ChArUco board's
squares.  Take the images with the robot's camera at the resolution the agent uses (or one of
the same field of view: the backend rescales).  The YAML it writes (``image_size``,
``camera_matrix``, ``dist_coeffs``) is what ``hal.kobot.camera.calibration`` points to.

``ir``: talks to the microcontroller over protocol v1, asks for the robot to be put on the
plain floor and then with its sensors on the brightest spot of the cue, averages the raw
readings of each floor sensor, and prints the ``hal.kobot.floor`` config snippet.  With
``--non-interactive`` it does not wait for Enter (it waits ``--settle-s`` after each
instruction), for scripts and tests.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from hal.cliutil import Parser, check_output_file, fail, interruptible, require_module
from hal.kobot import cvcompat
from hal.kobot.settings import SerialSettings
from kobot_agent import __version__

PROG = "kobot-calibrate"

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".pgm", ".tif", ".tiff")
MIN_IMAGES = 3


# -- camera -----------------------------------------------------------------------------------


Points = tuple[np.ndarray, np.ndarray]


def board_finder(cv2, args: Any) -> Callable[[np.ndarray], Points | None]:
    """A function from one image to the board's (object points in m, image points in px), or None."""
    if args.board == "chessboard":
        pattern = (args.cols, args.rows)
        flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
        criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3)
        grid = np.mgrid[0 : args.cols, 0 : args.rows].T.reshape(-1, 2)
        obj = np.hstack([grid * args.square_mm * 1e-3, np.zeros((len(grid), 1))]).astype(np.float32)

        def chessboard(gray: np.ndarray) -> Points | None:
            found, corners = cv2.findChessboardCorners(gray, pattern, flags=flags)
            if not found:
                return None
            corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), criteria)
            return obj, corners.reshape(-1, 2).astype(np.float32)

        return chessboard
    finder = cvcompat.CharucoFinder(charuco_board(args))

    def charuco(gray: np.ndarray) -> Points | None:
        obj, img = finder.find(gray)
        if len(obj) < 6:  # too few corners to constrain a view
            return None
        return obj.astype(np.float32), img.astype(np.float32)

    return charuco


def charuco_board(args: Any) -> Any:
    """The ChArUco board the arguments describe (``--cols`` x ``--rows`` squares)."""
    square, marker = args.square_mm * 1e-3, args.marker_mm * 1e-3
    return cvcompat.charuco_board(args.cols, args.rows, square, marker, cvcompat.dictionary(args.dictionary))


def calibrate_camera(args: Any) -> int:
    import cv2

    folder = Path(args.images)
    files = (
        sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES) if folder.is_dir() else []
    )
    if not files:
        fail(f"{folder}: no images", PROG)
    try:
        find_board = board_finder(cv2, args)
    except ValueError as exc:  # an unknown dictionary
        fail(f"--dictionary: {exc}", PROG)
    objs, imgs, size, used = [], [], None, []
    for path in files:
        gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if gray is None:
            print(f"  {path.name}: unreadable, skipped", file=sys.stderr)
            continue
        if size is None:
            size = (gray.shape[1], gray.shape[0])
        elif size != (gray.shape[1], gray.shape[0]):
            fail(
                f"{path.name} is {gray.shape[1]}x{gray.shape[0]}, the others {size[0]}x{size[1]}",
                PROG,
            )
        points = find_board(gray)
        print(f"  {path.name}: {'board found' if points else 'no board'}", file=sys.stderr)
        if points is not None:
            objs.append(points[0])
            imgs.append(points[1])
            used.append(path.name)
    if len(objs) < MIN_IMAGES:
        fail(
            f"the board was found in {len(objs)} images, need at least {MIN_IMAGES}",
            PROG,
            code=1,
        )
    flags = 0 if args.k3 else cv2.CALIB_FIX_K3
    rms, k, dist, _, _ = cv2.calibrateCamera(objs, imgs, size, None, None, flags=flags)
    dist = dist.ravel()[:5]
    hfov = math.degrees(2.0 * math.atan(0.5 * size[0] / k[0, 0]))
    out = Path(args.out)
    out.write_text(intrinsics_yaml(size, k, dist, rms, used, args.board), encoding="utf-8")
    print(
        f"kobot-calibrate: {len(used)}/{len(files)} images, rms {rms:.3f} px, "
        f"fx {k[0, 0]:.2f} fy {k[1, 1]:.2f} cx {k[0, 2]:.2f} cy {k[1, 2]:.2f} (hfov {hfov:.1f} deg) -> {out}"
    )
    print(f"set hal.kobot.camera.calibration: {out.resolve()}")
    return 0


def intrinsics_yaml(
    size: tuple[int, int], k: np.ndarray, dist: np.ndarray, rms: float, used: list[str], board: str
) -> str:
    """The intrinsics file the backend reads (plain YAML, numbers only)."""
    rows = ", ".join("[" + ", ".join(f"{v:.6f}" for v in row) + "]" for row in k)
    return (
        f"# camera intrinsics by kobot-calibrate camera ({board}, {len(used)} images, rms {rms:.4f} px)\n"
        f"image_size: [{size[0]}, {size[1]}]\n"
        f"camera_matrix: [{rows}]\n"
        f"dist_coeffs: [{', '.join(f'{v:.8f}' for v in dist)}]\n"
        f"rms_px: {rms:.6f}\n"
        f"images: [{', '.join(used)}]\n"
    )


# -- floor IR ---------------------------------------------------------------------------------


def sample_floor(link: Any, count: int, settle_s: float, timeout_s: float) -> np.ndarray:
    """``count`` distinct sensor reports received after ``settle_s``: their floor values (count x 4)."""
    start = time.monotonic() + settle_s
    deadline = start + timeout_s
    seen, values = -1, []
    while len(values) < count:
        now = time.monotonic()
        if now > deadline:
            raise TimeoutError(f"only {len(values)} of {count} sensor reports within {timeout_s:.1f} s")
        latest = link.fresh_report()
        if latest.rx_time >= start and latest.seq != seen:
            seen = latest.seq
            values.append(latest.report.floor)
        time.sleep(0.002)
    return np.asarray(values, dtype=np.float64)


def record_ir(link: Any, args: Any, prompt: Callable[[str], object]) -> tuple[np.ndarray, np.ndarray]:
    """Mean raw floor and bright values per sensor, prompting before each phase."""
    timeout = 5.0 + 0.1 * max(args.floor_samples, args.bright_samples)
    prompt("Put the robot on the plain floor, away from the cue, then press Enter: ")
    floor = sample_floor(link, args.floor_samples, args.settle_s, timeout)
    prompt("Put the robot with its floor sensors on the brightest spot of the cue, then press Enter: ")
    bright = sample_floor(link, args.bright_samples, args.settle_s, timeout)
    for name, v in (("floor", floor), ("bright", bright)):
        spread = " ".join(f"{s:.1f}" for s in v.std(axis=0))
        print(f"  {name}: mean {' '.join(f'{m:.1f}' for m in v.mean(axis=0))}, std {spread}", file=sys.stderr)
    return floor.mean(axis=0), bright.mean(axis=0)


def ir_snippet(floor: np.ndarray, bright: np.ndarray) -> str:
    """The ``hal.kobot.floor`` config block (front, back, left, right)."""
    f = ", ".join(f"{v:.1f}" for v in floor)
    b = ", ".join(f"{v:.1f}" for v in bright)
    return (
        f"hal:\n  kobot:\n    floor:\n      floor: [{f}]   # front, back, left, right\n      bright: [{b}]\n"
    )


def calibrate_ir(args: Any) -> int:
    from hal.backend import BackendFault
    from hal.kobot.mcu import McuLink, McuLinkConfig

    link = McuLink(McuLinkConfig(port=args.port, baud=args.baud))
    if args.non_interactive:

        def prompt(message: str) -> None:
            print(message.replace(", then press Enter: ", "."), file=sys.stderr)

    else:
        prompt = input
    try:
        link.start(timeout=3.0)
        floor, bright = record_ir(link, args, prompt)
    except (BackendFault, TimeoutError) as exc:
        fail(str(exc), PROG, code=1)
    except (EOFError, KeyboardInterrupt):
        fail("aborted", PROG, code=1)
    finally:
        link.close()
    print(ir_snippet(floor, bright), end="")
    weak = [i for i in range(4) if abs(bright[i] - floor[i]) < args.min_contrast]
    if weak:
        names = ", ".join(("front", "back", "left", "right")[i] for i in weak)
        print(
            f"kobot-calibrate: too little contrast on {names} (< {args.min_contrast:g} counts)",
            file=sys.stderr,
        )
        return 1
    return 0


def build_parser() -> Parser:
    p = Parser(prog=PROG, description="Calibrate the kobot camera or floor IR sensors.", version=__version__)
    sub = p.add_subparsers(dest="what", required=True)
    cam = sub.add_parser("camera", help="intrinsics from chessboard or ChArUco images")
    cam.add_argument("images", help="folder of calibration images")
    cam.add_argument("--board", choices=("chessboard", "charuco"), default="chessboard", help="board type")
    cam.add_argument("--cols", type=int, default=9, help="inner corners (chessboard) or squares (ChArUco)")
    cam.add_argument("--rows", type=int, default=6, help="inner corners (chessboard) or squares (ChArUco)")
    cam.add_argument("--square-mm", dest="square_mm", type=float, default=25.0, help="square edge (mm)")
    cam.add_argument(
        "--marker-mm", dest="marker_mm", type=float, default=18.0, help="ChArUco marker edge (mm)"
    )
    cam.add_argument("--dictionary", default="DICT_4X4_50", help="ChArUco marker dictionary")
    cam.add_argument("--k3", action="store_true", help="also fit the third radial coefficient")
    cam.add_argument("--out", default="intrinsics.yaml", help="the intrinsics file to write")
    ir = sub.add_parser("ir", help="raw floor and brightest values of the floor IR sensors")
    serial = SerialSettings()  # the same defaults as the agent's hal.kobot.serial
    ir.add_argument("--port", default=serial.port, help="the microcontroller's serial port")
    ir.add_argument("--baud", type=int, default=serial.baud, help="serial baud rate")
    ir.add_argument(
        "--floor-samples", dest="floor_samples", type=int, default=50, help="reports averaged on the floor"
    )
    ir.add_argument(
        "--bright-samples", dest="bright_samples", type=int, default=50, help="reports averaged on the cue"
    )
    ir.add_argument(
        "--settle-s", dest="settle_s", type=float, default=0.3, help="ignore reports this long (s)"
    )
    ir.add_argument(
        "--min-contrast",
        dest="min_contrast",
        type=float,
        default=20.0,
        help="fewest counts between floor and bright that pass",
    )
    ir.add_argument(
        "--non-interactive",
        dest="non_interactive",
        action="store_true",
        help="do not wait for Enter: wait --settle-s after each instruction",
    )
    return p


@interruptible("kobot-calibrate")
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.what == "camera":
        if min(args.cols, args.rows) < 2 or args.square_mm <= 0:
            fail("--cols and --rows >= 2 and --square-mm > 0", PROG)
        require_module("cv2", "kobot-calibrate camera", PROG)
        check_output_file(args.out, "--out", PROG)
        return calibrate_camera(args)
    if min(args.floor_samples, args.bright_samples) < 1 or args.settle_s < 0:
        fail("--floor-samples and --bright-samples >= 1, --settle-s >= 0", PROG)
    require_module("serial", "kobot-calibrate ir", PROG)
    return calibrate_ir(args)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
