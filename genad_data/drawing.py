"""Colours and drawing primitives shared by the pictures genad makes (OpenCV, BGR images)."""
from __future__ import annotations

from typing import Final

import cv2
import numpy as np

#: BGR colour of each detection class (None: categories outside the 10 classes).
CLASS_COLORS: Final[dict[str | None, tuple[int, int, int]]] = {
    "car": (60, 160, 255), "truck": (0, 110, 230), "construction_vehicle": (0, 200, 230), "bus": (0, 70, 200),
    "trailer": (80, 80, 200), "barrier": (180, 180, 180), "motorcycle": (200, 60, 200), "bicycle": (230, 120, 230),
    "pedestrian": (60, 220, 60), "traffic_cone": (0, 140, 255), None: (150, 150, 150),
}
#: BGR colour of each map class.
MAP_COLORS: Final[dict[str, tuple[int, int, int]]] = {
    "divider": (0, 200, 255), "ped_crossing": (255, 160, 60), "boundary": (230, 230, 230),
}
EGO_FUTURE_COLOR: Final[tuple[int, int, int]] = (255, 0, 255)

#: Edges of a box given its 8 corners in the devkit's order (genad_data.boxes), plus a cross on the front face.
BOX_EDGES: Final[tuple[tuple[int, int], ...]] = (
    (0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7), (0, 2), (1, 3),
)


def draw_wireframe(image: np.ndarray, corners_px: np.ndarray, color, thickness: int = 1) -> None:
    """Draw a projected box: ``corners_px`` (8, 2) pixel coordinates in the devkit's corner order."""
    pts = np.round(corners_px).astype(np.int32)
    for a, b in BOX_EDGES:
        cv2.line(image, tuple(pts[a]), tuple(pts[b]), color, thickness, cv2.LINE_AA)


def label(image: np.ndarray, text: str, origin=(6, 18), scale: float = 0.5) -> None:
    """White text with a dark outline."""
    cv2.putText(image, text, origin, cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(image, text, origin, cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1, cv2.LINE_AA)


def encode_png(image: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()
