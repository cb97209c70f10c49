"""kobot-markers and kobot-calibrate (camera on rendered chessboards, ir against the emulator)."""

from __future__ import annotations

import builtins
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
import yaml

cv2 = pytest.importorskip("cv2")
pytestmark = pytest.mark.robot

from hal.kobot import cvcompat  # noqa: E402
from tools import calibrate, markers  # noqa: E402


def png_info(path: Path) -> tuple[int, int, float]:
    """(width, height, dpi) from a PNG's IHDR and pHYs chunks."""
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, width, height, dpi = 8, 0, 0, 0.0
    while pos < len(data):
        (length,), tag = struct.unpack(">I", data[pos : pos + 4]), data[pos + 4 : pos + 8]
        body = data[pos + 8 : pos + 8 + length]
        assert struct.unpack(">I", data[pos + 8 + length : pos + 12 + length])[0] == zlib.crc32(tag + body)
        if tag == b"IHDR":
            width, height = struct.unpack(">II", body[:8])
        elif tag == b"pHYs":
            ppm, _, unit = struct.unpack(">IIB", body)
            assert unit == 1
            dpi = ppm * 0.0254
        pos += 12 + length
    return width, height, dpi


def test_marker_sheet_has_the_physical_size_at_its_dpi(tmp_path: Path) -> None:
    out = tmp_path / "sheet"
    assert markers.main(["--ids", "0", "3", "7", "--size-mm", "50", "--dpi", "300", "--out", str(out)]) == 0
    width, height, dpi = png_info(out.with_suffix(".png"))
    assert (width, height) == (round(210 / 25.4 * 300), round(297 / 25.4 * 300)) == (2480, 3508)
    assert dpi == pytest.approx(300, abs=0.01)
    page = cv2.imread(str(out.with_suffix(".png")), cv2.IMREAD_GRAYSCALE)
    ids, corners = cvcompat.MarkerDetector(cvcompat.dictionary("DICT_4X4_50")).detect(page)
    assert sorted(ids) == [0, 3, 7]
    edge_px = 50 / 25.4 * 300  # 590.55
    for q in corners:
        sides = np.linalg.norm(q - np.roll(q, -1, axis=0), axis=1)
        assert np.all(np.abs(sides - edge_px) < 2.0)  # ArUco's corners are good to a pixel
    pdf = out.with_suffix(".pdf").read_bytes()
    assert pdf.startswith(b"%PDF-1.4") and pdf.rstrip().endswith(b"%%EOF")
    assert b"/MediaBox [0 0 595.276 841.890]" in pdf and b"/Width 2480 /Height 3508" in pdf


def test_marker_sheet_rejects_an_id_the_dictionary_lacks(tmp_path: Path) -> None:
    with pytest.raises(SystemExit) as exc:
        markers.main(["--ids", "60", "--out", str(tmp_path / "x")])
    assert exc.value.code == 2


K_TRUE = np.array([[520.0, 0.0, 322.0], [0.0, 520.0, 236.0], [0.0, 0.0, 1.0]])


def chessboard_images(folder: Path, cols: int = 9, rows: int = 6, square_m: float = 0.025) -> None:
    """Views of a synthetic chessboard through K_TRUE (warpPerspective of a board texture)."""
    pps, border = 40, 40  # texture pixels per square, white border
    tex = np.full(((rows + 1) * pps + 2 * border, (cols + 1) * pps + 2 * border), 255, np.uint8)
    for r in range(rows + 1):
        for c in range(cols + 1):
            if (r + c) % 2 == 0:
                tex[border + r * pps : border + (r + 1) * pps, border + c * pps : border + (c + 1) * pps] = 0
    # board metres -> texture pixels (inner corner (0, 0) on the boundary between pixel centres)
    s = np.array(
        [[pps / square_m, 0, border + pps - 0.5], [0, pps / square_m, border + pps - 0.5], [0, 0, 1]]
    )
    views_of(tex, s, np.array([(cols - 1) * square_m / 2, (rows - 1) * square_m / 2, 0.0]), folder)


def views_of(tex: np.ndarray, s: np.ndarray, centre: np.ndarray, folder: Path) -> None:
    """Six views through K_TRUE of a board texture; ``s`` maps board metres to texture pixels."""
    views = [(0, 0, 0.45), (25, 0, 0.5), (-25, 10, 0.5), (0, 30, 0.55), (10, -30, 0.5), (-20, -20, 0.6)]
    for k, (ax, ay, z) in enumerate(views):
        rot, _ = cv2.Rodrigues(np.radians([ax, ay, 5.0 * k]))
        t = np.array([0.01 * k, -0.01 * k, z]) - rot @ centre
        h = K_TRUE @ np.column_stack([rot[:, 0], rot[:, 1], t]) @ np.linalg.inv(s)
        img = cv2.warpPerspective(tex, h, (640, 480), flags=cv2.INTER_AREA, borderValue=128)
        cv2.imwrite(str(folder / f"view-{k:02d}.png"), img)


def test_calibrate_camera_recovers_the_focal_length(tmp_path: Path) -> None:
    images = tmp_path / "images"
    images.mkdir()
    chessboard_images(images)
    out = tmp_path / "intrinsics.yaml"
    args = ["camera", str(images), "--cols", "9", "--rows", "6", "--square-mm", "25", "--out", str(out)]
    assert calibrate.main(args) == 0
    data = yaml.safe_load(out.read_text())
    assert data["image_size"] == [640, 480] and len(data["images"]) == 6
    k = np.array(data["camera_matrix"])
    assert k[0, 0] == pytest.approx(520, rel=0.02) and k[1, 1] == pytest.approx(520, rel=0.02)
    assert abs(k[0, 2] - 322) < 5 and abs(k[1, 2] - 236) < 5
    from hal.kobot.backend import load_intrinsics  # the backend reads it, rescaled to its size

    k_small, dist = load_intrinsics(out, (320, 240))
    assert k_small[0, 0] == pytest.approx(k[0, 0] / 2) and len(dist) == 5


def test_calibrate_camera_with_a_charuco_board(tmp_path: Path) -> None:
    """The ChArUco path: board drawn and found through cvcompat on either aruco API."""
    cols, rows, square, marker, pps, margin = 7, 5, 0.03, 0.022, 60, 40
    board = cvcompat.charuco_board(cols, rows, square, marker, cvcompat.dictionary("DICT_4X4_50"))
    tex = cvcompat.charuco_image(board, (cols * pps + 2 * margin, rows * pps + 2 * margin), margin)
    # board metres (origin at the top-left square's corner, y down the image) -> texture pixels
    s = np.array([[pps / square, 0, margin - 0.5], [0, pps / square, margin - 0.5], [0, 0, 1]])
    images = tmp_path / "images"
    images.mkdir()
    views_of(tex, s, np.array([cols * square / 2, rows * square / 2, 0.0]), images)
    out = tmp_path / "intrinsics.yaml"
    args = ["camera", str(images), "--board", "charuco", "--cols", str(cols), "--rows", str(rows)]
    args += ["--square-mm", "30", "--marker-mm", "22", "--out", str(out)]
    assert calibrate.main(args) == 0
    data = yaml.safe_load(out.read_text())
    assert len(data["images"]) == 6 and data["rms_px"] < 0.5
    k = np.array(data["camera_matrix"])
    assert k[0, 0] == pytest.approx(520, rel=0.02) and k[1, 1] == pytest.approx(520, rel=0.02)
    assert abs(k[0, 2] - 322) < 5 and abs(k[1, 2] - 236) < 5


def test_calibrate_rejects_an_unknown_dictionary(tmp_path: Path, capsys) -> None:
    cv2.imwrite(str(tmp_path / "blank.png"), np.full((48, 64), 128, np.uint8))
    with pytest.raises(SystemExit) as exc:
        calibrate.main(["camera", str(tmp_path), "--board", "charuco", "--dictionary", "DICT_9X9_1"])
    assert exc.value.code == 2
    assert capsys.readouterr().err.strip() == (
        "kobot-calibrate: error: --dictionary: unknown ArUco dictionary 'DICT_9X9_1'"
    )


def test_calibrate_camera_needs_boards(tmp_path: Path) -> None:
    cv2.imwrite(str(tmp_path / "blank.png"), np.full((48, 64), 128, np.uint8))
    with pytest.raises(SystemExit) as exc:
        calibrate.main(["camera", str(tmp_path), "--out", str(tmp_path / "k.yaml")])
    assert exc.value.code == 1 and not (tmp_path / "k.yaml").exists()


FLOOR, BRIGHT = (60, 70, 80, 90), (900, 880, 860, 40)  # the last sensor reads lower when bright


class FloorSensors:
    """The emulator's sensor callback: a floor reading that jitters by +-3 around ``level``.

    Never below 0, as no ADC reads: before the first prompt the level is 0, and a -3 there made
    the emulator's report unencodable (unsigned counts), which stopped its thread and left the
    tool with stale data whenever a loaded machine let a report go out before the prompt.
    """

    def __init__(self) -> None:
        self.level = (0, 0, 0, 0)
        self.calls = 0

    def __call__(self):
        from hal.kobot.mcu_emulator import SensorValues

        self.calls += 1
        jitter = 3 if self.calls % 2 else -3
        return SensorValues(tuple(max(0, v + jitter) for v in self.level))


def test_calibrate_ir_records_floor_and_bright(monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    pytest.importorskip("serial")
    from hal.kobot.mcu_emulator import McuEmulator

    sensors = FloorSensors()
    prompts: list[str] = []

    def fake_input(message: str) -> str:
        prompts.append(message)
        sensors.level = FLOOR if len(prompts) == 1 else BRIGHT  # the user moved the robot
        return ""

    monkeypatch.setattr(builtins, "input", fake_input)
    with McuEmulator(sensors) as emu:
        args = [
            "ir",
            "--port",
            emu.path,
            "--floor-samples",
            "10",
            "--bright-samples",
            "10",
            "--settle-s",
            "0.1",
        ]
        assert calibrate.main(args) == 0
    assert len(prompts) == 2 and "floor" in prompts[0] and "brightest" in prompts[1]
    snippet = yaml.safe_load(capsys.readouterr().out)
    floor = snippet["hal"]["kobot"]["floor"]
    # each reading is level +-3, alternating; on a loaded machine the sampler may miss a report,
    # so the mean is within 3 of the level (the two levels are hundreds apart)
    assert floor["floor"] == pytest.approx(FLOOR, abs=3.0) and floor["bright"] == pytest.approx(
        BRIGHT, abs=3.0
    )
    from hal.kobot.backend import parse_settings  # the snippet is valid backend config

    parsed = parse_settings({"odometry": {"ticks_per_rev": 1000}, "floor": floor})
    assert parsed.floor.bright == pytest.approx(tuple(floor["bright"]))  # read back as written
    assert parsed.floor.floor == pytest.approx(tuple(floor["floor"]))


def test_calibrate_ir_non_interactive_flags_missing_contrast(capsys) -> None:
    pytest.importorskip("serial")
    from hal.kobot.mcu_emulator import McuEmulator

    sensors = FloorSensors()
    sensors.level = FLOOR  # nobody moves the robot
    with McuEmulator(sensors) as emu:
        args = [
            "ir",
            "--port",
            emu.path,
            "--floor-samples",
            "5",
            "--bright-samples",
            "5",
            "--non-interactive",
        ]
        assert calibrate.main(args) == 1
    captured = capsys.readouterr()
    assert "too little contrast on front, back, left, right" in captured.err
    assert "floor:" in captured.out
