"""``kobot-markers``: printable sheets of ArUco markers at their exact physical size.

    kobot-markers [--sheet landmarks|robots|corners] [--config FILE] [--arena-config FILE]
                  [--ids 0 1 2 ...] [--size-mm 50] [--dictionary DICT_4X4_50]
                  [--dpi 300] [--paper a4|letter] [--out markers]

Three sheets:

- ``landmarks`` (the default): the robots' landmarks for the arena's walls.  Ids, size and
  dictionary default to the agent's config (``--config``): ``controller.landmark_ids`` and
  ``hal.kobot.landmarks``.
- ``robots``: the robot-top markers of the station's overhead camera (docs/arena.md ("The overhead camera")),
  one per robot, each with a one-module white border cut to a card that fits a Kobot's top, an
  arrow above it for the robot's front (glue it with the arrow forward) and its id below, both
  outside the cut.  Ids (default: the first ten of ``overhead.robot_ids``; a robot's is its
  inventory ``mocap_id``), size and dictionary default to the overhead camera's settings: the
  ``overhead`` section of kobot-arena's config file (``--arena-config``), else its defaults.
- ``corners``: the four arena-corner markers, one per page, each labelled with the arena point
  its centre goes on.

Writes ``OUT.png`` (with its dpi in the file, pHYs) and ``OUT.pdf`` (the same raster placed at
the page's physical size); further pages go to ``OUT-2.png`` and so on, and into the one PDF.
``--size-mm`` is the edge of the black square, as the detector's marker length.  Each marker has
a white quiet zone (1.5 modules; 1 on the robot-top cards), cut marks at the corners of its
card, and its label under it; every page has a 100 mm scale bar.  Print at 100 % ("actual
size"), then measure the bar.  No dependency beyond OpenCV and zlib: the PDF is written by hand,
the PNG by the project's one PNG writer (hal/png.py).
"""

from __future__ import annotations

import math
import sys
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from hal.cliutil import Parser, check_output_file, fail, interruptible, require_module
from hal.config import ConfigError
from hal.png import write_png
from kobot_agent import __version__

PROG = "kobot-markers"
PAPERS_MM = {"a4": (210.0, 297.0), "letter": (215.9, 279.4)}
MARGIN_MM = 8.0
GUTTER_MM = 5.0
QUIET_MODULES = 1.5
#: a robot-top card's white border (modules): the widest that keeps the card on a Kobot's top
ROBOT_QUIET_MODULES = 1.0
CUT_MARK_MM = 5.0
ARROW_MM = 8.0
SHEETS = ("landmarks", "robots", "corners")
ROBOT_SHEET_COUNT = 10


def mm_to_px(mm: float, dpi: float) -> int:
    """Whole pixels for a length in mm at ``dpi``."""
    return round(mm / 25.4 * dpi)


def render_pages(
    ids: list[int],
    size_mm: float,
    dictionary: str,
    dpi: float = 300.0,
    paper: str = "a4",
    *,
    quiet_modules: float = QUIET_MODULES,
    labels: list[str] | None = None,
    front_arrow: bool = False,
    per_page: int | None = None,
) -> list[np.ndarray]:
    """The sheet's pages as white uint8 grayscale images of the paper's size at ``dpi``.

    ``labels`` (default: id, dictionary and size) go under each card; ``front_arrow`` draws an
    arrow above each card, pointing at its printed top edge (a robot's front); ``per_page`` caps
    the cards on a page.
    """
    import cv2

    from hal.kobot import cvcompat

    aruco = cvcompat.dictionary(dictionary)
    modules = int(aruco.markerSize) + 2
    pw, ph = (mm_to_px(v, dpi) for v in PAPERS_MM[paper])
    edge = mm_to_px(size_mm, dpi)
    quiet = math.ceil(quiet_modules * edge / modules)
    label_h = mm_to_px(6.0, dpi)
    arrow_h = mm_to_px(ARROW_MM, dpi) if front_arrow else 0
    card_w, card_h = edge + 2 * quiet, arrow_h + edge + 2 * quiet + label_h
    margin, gutter = mm_to_px(MARGIN_MM, dpi), mm_to_px(GUTTER_MM, dpi)
    usable_h = ph - 2 * margin - mm_to_px(14.0, dpi)  # room for the scale bar
    cols = max(1, (pw - 2 * margin + gutter) // (card_w + gutter))
    rows = max(1, (usable_h + gutter) // (card_h + gutter))
    if card_w > pw - 2 * margin or card_h > usable_h:
        raise ValueError(f"a {size_mm} mm marker does not fit on {paper}")
    fit = cols * rows if per_page is None else max(1, min(per_page, cols * rows))
    cols = min(cols, fit)
    if labels is None:
        labels = [f"id {marker_id}  {dictionary}  {size_mm:g} mm" for marker_id in ids]
    pages = []
    for start in range(0, len(ids), fit):
        page = np.full((ph, pw), 255, dtype=np.uint8)
        x0 = (pw - (cols * card_w + (cols - 1) * gutter)) // 2
        for k, marker_id in enumerate(ids[start : start + fit]):
            r, c = divmod(k, cols)
            x, y = x0 + c * (card_w + gutter), margin + r * (card_h + gutter)
            if front_arrow:
                _arrow(cv2, page, x + card_w // 2, y, arrow_h)
                y += arrow_h
            marker = cvcompat.marker_image(aruco, marker_id, edge)
            page[y + quiet : y + quiet + edge, x + quiet : x + quiet + edge] = marker
            # the cut goes round the marker and its quiet zone only: arrow and label stay outside
            _cut_marks(cv2, page, x, y, card_w, edge + 2 * quiet, mm_to_px(CUT_MARK_MM, dpi))
            _text(cv2, page, labels[start + k], x + quiet, y + 2 * quiet + edge, edge, label_h)
        _scale_bar(cv2, page, dpi, margin)
        pages.append(page)
    return pages


def _arrow(cv2, page: np.ndarray, cx: int, y: int, height: int) -> None:
    """An upward arrow, ``height`` tall, centred on ``cx``, for the robot's front."""
    tip, base = y + height // 8, y + height - height // 8
    half = max(2, height // 3)
    pts = np.array([[cx, tip], [cx - half, tip + half], [cx + half, tip + half]], dtype=np.int32)
    cv2.fillConvexPoly(page, pts, 0, cv2.LINE_AA)
    cv2.line(page, (cx, tip + half), (cx, base), 0, max(1, height // 10))


def _cut_marks(cv2, page: np.ndarray, x: int, y: int, w: int, h: int, length: int) -> None:
    """Thin L-shaped marks just outside each corner of the card, never on it."""
    gap = max(2, length // 5)
    for cx, sx in ((x, -1), (x + w, 1)):
        for cy, sy in ((y, -1), (y + h, 1)):
            cv2.line(page, (cx + sx * gap, cy), (cx + sx * (gap + length), cy), 0, 1)
            cv2.line(page, (cx, cy + sy * gap), (cx, cy + sy * (gap + length)), 0, 1)


def _text(cv2, page: np.ndarray, text: str, x: int, y: int, width: int, height: int) -> None:
    font = cv2.FONT_HERSHEY_SIMPLEX
    (tw, th), _ = cv2.getTextSize(text, font, 1.0, 2)
    scale = min(0.5 * height / th, width / tw)
    thick = max(1, round(2 * scale))
    (_, th), _ = cv2.getTextSize(text, font, scale, thick)
    cv2.putText(page, text, (x, y + (height + th) // 2), font, scale, 0, thick, cv2.LINE_AA)


def _scale_bar(cv2, page: np.ndarray, dpi: float, margin: int) -> None:
    """A 100 mm bar with cm ticks along the bottom margin, to check the print scale."""
    ph, pw = page.shape
    y, x = ph - margin - mm_to_px(8.0, dpi), margin
    length, tick = mm_to_px(100.0, dpi), mm_to_px(2.0, dpi)
    page[y : y + max(2, tick // 4), x : x + length] = 0
    for k in range(11):
        xi = x + mm_to_px(10.0 * k, dpi)
        page[y - tick : y, max(0, xi - 1) : xi + 1] = 0
    label = "100 mm: print at 100 % (actual size) and check this bar"
    _text(cv2, page, label, x, y + tick, pw - 2 * margin, mm_to_px(6.0, dpi))


def write_pdf(path: Path, pages: list[np.ndarray], paper_mm: tuple[float, float]) -> None:
    """A PDF with each page image filling a page of ``paper_mm`` (grayscale, Flate)."""
    wpt, hpt = (v / 25.4 * 72.0 for v in paper_mm)
    n = len(pages)
    objects: list[bytes] = [
        b"<< /Type /Catalog /Pages 2 0 R >>",
        b"<< /Type /Pages /Kids [%s] /Count %d >>"
        % (" ".join(f"{3 + 3 * i} 0 R" for i in range(n)).encode(), n),
    ]
    for i, img in enumerate(pages):
        image_no, content_no = 4 + 3 * i, 5 + 3 * i  # the page itself is object 3 + 3 * i
        box = b"/MediaBox [0 0 %.3f %.3f]" % (wpt, hpt)
        res = b"/Resources << /XObject << /Im0 %d 0 R >> >>" % image_no
        objects.append(b"<< /Type /Page /Parent 2 0 R %s %s /Contents %d 0 R >>" % (box, res, content_no))
        data = zlib.compress(np.ascontiguousarray(img).tobytes(), 6)
        h, w = img.shape
        objects.append(
            b"<< /Type /XObject /Subtype /Image /Width %d /Height %d /ColorSpace /DeviceGray "
            b"/BitsPerComponent 8 /Filter /FlateDecode /Length %d >>\nstream\n"
            % (w, h, len(data))
            + data
            + b"\nendstream"
        )
        content = b"q %.3f 0 0 %.3f 0 0 cm /Im0 Do Q" % (wpt, hpt)
        objects.append(b"<< /Length %d >>\nstream\n" % len(content) + content + b"\nendstream")
    out = bytearray(b"%PDF-1.4\n%\xe2\xe3\xcf\xd3\n")
    offsets = []
    for k, body in enumerate(objects, start=1):
        offsets.append(len(out))
        out += b"%d 0 obj\n" % k + body + b"\nendobj\n"
    xref = len(out)
    out += b"xref\n0 %d\n0000000000 65535 f \n" % (len(objects) + 1)
    out += b"".join(b"%010d 00000 n \n" % o for o in offsets)
    out += b"trailer\n<< /Size %d /Root 1 0 R >>\nstartxref\n%d\n%%%%EOF\n" % (len(objects) + 1, xref)
    path.write_bytes(bytes(out))


def build_parser() -> Parser:
    from hal.kobot.settings import LandmarkSettings

    lm = LandmarkSettings()  # what the config gives when it does not say
    p = Parser(prog=PROG, description="Write a printable sheet of ArUco markers.", version=__version__)
    p.add_argument(
        "--sheet",
        choices=SHEETS,
        default="landmarks",
        help="landmarks (the arena's walls), robots (robot-top markers) or corners (the overhead "
        "camera's four floor markers)",
    )
    p.add_argument(
        "--config", type=Path, help="landmarks: agent config to take ids, size and dictionary from"
    )
    p.add_argument(
        "--arena-config",
        type=Path,
        help="robots, corners: kobot-arena's config file (its overhead section: ids, size, dictionary)",
    )
    p.add_argument(
        "--ids",
        type=int,
        nargs="+",
        help="marker ids (default: controller.landmark_ids; robots: the first ten of overhead.robot_ids; "
        "corners: overhead.corner_ids)",
    )
    p.add_argument(
        "--size-mm",
        type=float,
        help=f"edge of the black square in mm (default: the config's, {lm.marker_length_m * 1000:g} for "
        "landmarks, overhead.robot_marker_m or overhead.corner_marker_m)",
    )
    p.add_argument(
        "--dictionary",
        help=f"ArUco dictionary (default: the config's, {lm.dictionary} for landmarks, overhead.dictionary)",
    )
    p.add_argument("--dpi", type=float, default=300.0, help="print resolution")
    p.add_argument("--paper", choices=sorted(PAPERS_MM), default="a4", help="paper size")
    p.add_argument(
        "--out", type=Path, default=Path("markers"), help="output path without suffix (OUT.png, OUT.pdf)"
    )
    return p


def landmark_sheet(args: Any) -> tuple[list[int], float, str, dict[str, Any]]:
    """Ids, size (mm), dictionary and layout of the landmark sheet, from the agent's config."""
    from kobot_agent.config import load_config

    cfg = load_config(args.config, complete=False)  # the landmarks only: no calibration needed yet
    lm = cfg.hal.kobot.landmarks
    return list(lm.ids or cfg.controller.landmark_ids), lm.marker_length_m * 1000.0, lm.dictionary, {}


def overhead_sheet(args: Any) -> tuple[list[int], float, str, dict[str, Any]]:
    """Ids, size (mm), dictionary and layout of the robot-top or corner sheet."""
    from hal.config import build, read_yaml_file
    from tools.arena.sources.overhead import OverheadSettings

    data = read_yaml_file(args.arena_config, "config file") if args.arena_config else {}
    section = data.get("overhead") or {}
    ov = build(OverheadSettings, section, "overhead.")
    if args.sheet == "robots":
        first, last = ov.robot_ids
        ids = list(range(first, min(last, first + ROBOT_SHEET_COUNT - 1) + 1))
        layout = {"quiet_modules": ROBOT_QUIET_MODULES, "front_arrow": True}
        return ids, ov.robot_marker_m * 1000.0, ov.dictionary, layout
    points = dict(zip(ov.corner_ids, ov.corner_points().tolist(), strict=True))
    labels = {i: f"id {i}  centre on the floor at arena ({x:g}, {y:g}) m" for i, (x, y) in points.items()}
    return list(ov.corner_ids), ov.corner_marker_m * 1000.0, ov.dictionary, {"per_page": 1, "labels": labels}


@interruptible("kobot-markers")
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    require_module("cv2", PROG, PROG)
    try:
        ids, size_mm, dictionary, layout = (landmark_sheet if args.sheet == "landmarks" else overhead_sheet)(
            args
        )
    except ConfigError as exc:
        fail(str(exc), PROG)
    ids = args.ids if args.ids is not None else ids
    size_mm = args.size_mm if args.size_mm is not None else size_mm
    dictionary = args.dictionary or dictionary
    if not ids or len(set(ids)) != len(ids) or size_mm <= 0 or args.dpi < 72:
        fail("need distinct ids, a positive --size-mm and --dpi >= 72", PROG)
    labels = layout.pop("labels", None)
    if labels is not None:  # corners: each says where it goes (an id of --ids it does not know: plain)
        layout["labels"] = [labels.get(i, f"id {i}") + f"  {dictionary}  {size_mm:g} mm" for i in ids]
    out = args.out
    for name in (out.with_suffix(".png"), out.with_suffix(".pdf")):
        check_output_file(name, "--out", PROG)
    try:
        pages = render_pages(ids, size_mm, dictionary, args.dpi, args.paper, **layout)
    except (AttributeError, ValueError) as exc:  # unknown dictionary, id out of range, too big
        fail(f"{dictionary}, ids {ids}, {size_mm} mm: {exc}", PROG)
    except Exception as exc:  # cv2.error: an id the dictionary does not have
        fail(f"{dictionary}, ids {ids}: {' '.join(str(exc).split())[:200]}", PROG)
    names = [out.with_suffix(".png") if i == 0 else Path(f"{out}-{i + 1}.png") for i in range(len(pages))]
    for name, page in zip(names, pages, strict=True):
        write_png(name, page, args.dpi)
    write_pdf(out.with_suffix(".pdf"), pages, PAPERS_MM[args.paper])
    edge_px = mm_to_px(size_mm, args.dpi)
    print(
        f"kobot-markers: {len(ids)} markers ({args.sheet}, {dictionary}, {size_mm:g} mm = {edge_px} px "
        f"at {args.dpi:g} dpi) on {len(pages)} page(s): "
        + ", ".join(map(str, [*names, out.with_suffix(".pdf")])),
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
