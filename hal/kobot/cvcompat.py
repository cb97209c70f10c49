"""OpenCV's two ArUco APIs behind one small interface, from OpenCV 4.6 to 5.x.

OpenCV 4.7 replaced the aruco module's free functions with classes.  Raspberry Pi OS Bookworm
(Debian 12) ships 4.6, so a robot gets the legacy API; pip gives 4.10 or 5.x, the new one.
Legacy -> new: ``DetectorParameters_create()`` -> ``DetectorParameters()``; ``detectMarkers(img,
dict, parameters=p)`` -> ``ArucoDetector(dict, p).detectMarkers(img)``; ``drawMarker`` ->
``generateImageMarker``; ``CharucoBoard_create(c, r, ...)`` -> ``CharucoBoard((c, r), ...)``;
``interpolateCornersCharuco`` -> ``CharucoDetector.detectBoard``; ``board.draw`` ->
``board.generateImage``.  Both draw ChArUco boards in the same layout.  Outside aruco: 4.x
iterates ``undistortPoints`` to convergence as ``undistortPointsIter(..., criteria)``, 5.x as
``undistortPoints(..., criteria=...)`` (and has no ``undistortPointsIter``).

The API is chosen by what the module has (``ArucoDetector``), never by the version string:
distributions patch and backport.  Beware of 4.6's ``DetectorParameters``: the name exists
(it is the type that ``DetectorParameters_create`` returns) but calling it builds a wrapper
around a null pointer, and the first attribute read or write kills the process with SIGSEGV.
That was the agent's signal 11 on Bookworm; only :func:`detector_parameters` makes them.

cv2 is imported on first use: the simulator imports ``hal`` without OpenCV.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def _aruco() -> Any:
    import cv2

    return cv2.aruco


def has_new_api() -> bool:
    """True for the class-based aruco API of OpenCV 4.7 and later."""
    return hasattr(_aruco(), "ArucoDetector")


def dictionary(name: str) -> Any:
    """A predefined dictionary by name (``DICT_4X4_50``); ValueError for an unknown name."""
    aruco = _aruco()
    code = getattr(aruco, name, None) if name.startswith("DICT_") else None
    if not isinstance(code, int):
        raise ValueError(f"unknown ArUco dictionary {name!r}")
    return aruco.getPredefinedDictionary(code)  # present in both APIs


def detector_parameters() -> Any:
    """Default detector parameters, safe to read and write on every OpenCV."""
    aruco = _aruco()
    if has_new_api():
        return aruco.DetectorParameters()
    return aruco.DetectorParameters_create()  # never DetectorParameters() on 4.6: see above


class MarkerDetector:
    """``detect(gray)`` -> (ids, corners): every marker of ``dictionary`` in a grayscale image.

    ``ids`` is a list of ints, ``corners`` a matching list of 4x2 float64 arrays in ArUco's
    order (top-left, top-right, bottom-right, bottom-left).  Both empty when nothing is found,
    whatever the OpenCV (4.x says ``None``, 5.x an empty array).
    """

    def __init__(self, dictionary: Any, parameters: Any | None = None) -> None:
        aruco = _aruco()
        self.dictionary = dictionary
        self.parameters = detector_parameters() if parameters is None else parameters
        if has_new_api():
            self._detect = aruco.ArucoDetector(dictionary, self.parameters).detectMarkers
        else:
            legacy = aruco.detectMarkers
            self._detect = lambda img: legacy(img, dictionary, parameters=self.parameters)

    def detect(self, gray: np.ndarray) -> tuple[list[int], list[np.ndarray]]:
        corners, ids, _ = self._detect(gray)
        return unpack_markers(corners, ids)


def unpack_markers(corners: Any, ids: Any) -> tuple[list[int], list[np.ndarray]]:
    """OpenCV's (corners, ids) as plain lists; ``ids`` None or empty means no markers."""
    if ids is None or len(ids) == 0:
        return [], []
    flat = [int(i) for i in np.asarray(ids).ravel()]
    quads = [np.asarray(q, dtype=np.float64).reshape(4, 2) for q in corners]
    if len(quads) != len(flat):
        raise ValueError(f"{len(flat)} marker ids but {len(quads)} corner sets")
    return flat, quads


def marker_image(dictionary: Any, marker_id: int, side_px: int, border_bits: int = 1) -> np.ndarray:
    """The marker's uint8 image, ``side_px`` square (black border ``border_bits`` cells wide).

    An id the dictionary lacks raises ValueError (OpenCV's own error differs between versions).
    """
    count = int(dictionary.bytesList.shape[0])
    if not 0 <= marker_id < count:
        raise ValueError(f"marker id {marker_id} is not in a {count}-marker dictionary")
    aruco = _aruco()
    if hasattr(aruco, "generateImageMarker"):
        return aruco.generateImageMarker(dictionary, int(marker_id), int(side_px), borderBits=border_bits)
    return aruco.drawMarker(dictionary, int(marker_id), int(side_px), borderBits=border_bits)


def charuco_board(cols: int, rows: int, square_m: float, marker_m: float, dictionary: Any) -> Any:
    """A ChArUco board of ``cols`` x ``rows`` squares (OpenCV's current layout on both APIs)."""
    aruco = _aruco()
    if has_new_api():
        return aruco.CharucoBoard((int(cols), int(rows)), float(square_m), float(marker_m), dictionary)
    return aruco.CharucoBoard_create(int(cols), int(rows), float(square_m), float(marker_m), dictionary)


def charuco_image(board: Any, size: tuple[int, int], margin_px: int = 0) -> np.ndarray:
    """The board drawn into a ``size`` (width, height) uint8 image, for printing and tests."""
    size = (int(size[0]), int(size[1]))
    if hasattr(board, "generateImage"):
        return board.generateImage(size, marginSize=margin_px, borderBits=1)
    return board.draw(size, marginSize=margin_px, borderBits=1)


def _chessboard_corners(board: Any) -> np.ndarray:
    if hasattr(board, "getChessboardCorners"):
        corners = board.getChessboardCorners()
    else:
        corners = board.chessboardCorners
    return np.asarray(corners, dtype=np.float64).reshape(-1, 3)


class CharucoFinder:
    """``find(gray)`` -> (object points N x 3 in m, image points N x 2 in px) of a ChArUco board."""

    def __init__(self, board: Any) -> None:
        self.board = board
        self._object = _chessboard_corners(board)
        self._new = has_new_api()
        if self._new:
            self._detector = _aruco().CharucoDetector(board)
        else:
            self._markers = MarkerDetector(board.dictionary)

    def find(self, gray: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self._new:
            corners, ids, _, _ = self._detector.detectBoard(gray)
        else:
            marker_ids, quads = self._markers.detect(gray)
            corners, ids = None, None
            if marker_ids:
                marker_corners = [q.reshape(1, 4, 2).astype(np.float32) for q in quads]
                ids_arr = np.asarray(marker_ids, dtype=np.int32).reshape(-1, 1)
                interpolate = _aruco().interpolateCornersCharuco
                _, corners, ids = interpolate(marker_corners, ids_arr, gray, self.board)
        if ids is None or len(ids) == 0:
            return np.empty((0, 3)), np.empty((0, 2))
        index = np.asarray(ids).ravel().astype(int)
        return self._object[index], np.asarray(corners, dtype=np.float64).reshape(-1, 2)


def undistort_points(
    points: np.ndarray,
    camera_matrix: np.ndarray,
    dist_coeffs: np.ndarray,
    new_matrix: np.ndarray | None = None,
) -> np.ndarray:
    """Ideal (undistorted) pixel coordinates of distorted ``points`` (N x 2), N x 2 float64.

    Iterated to convergence: the default 5 iterations leave pixels of error near the corners
    of a wide lens.  ``new_matrix`` (default ``camera_matrix``) is the ideal image's camera.
    """
    import cv2

    src = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 1, 2)
    k = np.asarray(camera_matrix, dtype=np.float64)
    dist = np.asarray(dist_coeffs, dtype=np.float64).ravel()
    p = k if new_matrix is None else np.asarray(new_matrix, dtype=np.float64)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)
    if hasattr(cv2, "undistortPointsIter"):
        out = cv2.undistortPointsIter(src, k, dist, None, p, criteria)
    else:
        out = cv2.undistortPoints(src, k, dist, None, None, p, criteria)
    return np.asarray(out, dtype=np.float64).reshape(-1, 2)
