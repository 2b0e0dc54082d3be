"""Marker colours: names, ``#RRGGBB`` strings, RGB triples and hues, for rendering and tracking.

The renderer needs fully saturated RGB colours (:func:`marker_rgb`); the HSV tracker needs hues
(:func:`parse_marker_colors`). Both accept the same names, so one ``--marker-colors`` string
describes a video on the way in and on the way out.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

__all__ = [
    "DEFAULT_FIDUCIAL_SIZE_MM",
    "MARKER_TYPES",
    "FiducialMarkers",
    "COLOR_HUES_DEG",
    "DEFAULT_MARKER_COLORS",
    "DEFAULT_MARKER_RADIUS_MM",
    "COLOR_RGB",
    "DEFAULT_MARKER_HUES",
    "marker_rgb",
    "parse_marker_colors",
    "rgb_hue_deg",
]

#: Marker colours (RGB) at P0, P1, P2.
DEFAULT_MARKER_COLORS: tuple[tuple[int, int, int], ...] = ((255, 0, 0), (0, 255, 0), (0, 0, 255))
#: Marker disc radius [mm] on the mechanism (the renderer draws it, the frame check keeps it in).
DEFAULT_MARKER_RADIUS_MM = 9.0
#: Colour names accepted for markers, as hue [deg].
COLOR_HUES_DEG = {
    "red": 0.0,
    "orange": 30.0,
    "yellow": 60.0,
    "green": 120.0,
    "cyan": 180.0,
    "blue": 240.0,
    "magenta": 300.0,
}
DEFAULT_MARKER_HUES = ("red", "green", "blue")

#: Saturated RGB of the colour names (the renderer needs max - min = 255).
COLOR_RGB = {
    "red": (255, 0, 0),
    "orange": (255, 128, 0),
    "yellow": (255, 255, 0),
    "green": (0, 255, 0),
    "cyan": (0, 255, 255),
    "blue": (0, 0, 255),
    "magenta": (255, 0, 255),
}


def _split3(spec: str | Sequence[Any]) -> list[Any]:
    items = [s.strip() for s in spec.split(",")] if isinstance(spec, str) else list(spec)
    if len(items) != 3:
        raise ValueError(
            f"marker colours {spec!r}: need three (P0, P1, P2), e.g. 'red,green,blue', "
            "'0,120,240' (hue in deg) or '#ff0000,#00ff00,#0000ff'"
        )
    return items


def marker_rgb(spec: str | Sequence[Any]) -> tuple[tuple[int, int, int], ...]:
    """Three RGB triples from names, ``#RRGGBB`` strings or RGB triples (for rendering)."""
    out = []
    for item in _split3(spec):
        if isinstance(item, str):
            text = item.strip().lower()
            if text in COLOR_RGB:
                out.append(COLOR_RGB[text])
                continue
            if text.startswith("#") and len(text) == 7:
                try:
                    out.append(tuple(int(text[i : i + 2], 16) for i in (1, 3, 5)))
                    continue
                except ValueError:
                    pass
            raise ValueError(
                f"marker colour {item!r} is not a name ({', '.join(COLOR_RGB)}) or #RRGGBB"
            )
        out.append(tuple(int(v) for v in item))
    return tuple(out)  # type: ignore[return-value]


def parse_marker_colors(spec: str | Sequence[Any] | None) -> tuple[float, float, float]:
    """Three marker hues [deg] from ``"red,green,blue"``, hue numbers or ``#RRGGBB`` items."""
    if spec is None:
        spec = DEFAULT_MARKER_HUES
    items = _split3(spec)
    hues = []
    for item in items:
        hue = _hue_of(item)
        if hue is None:
            raise ValueError(
                f"marker colour {item!r} is not a name ({', '.join(COLOR_HUES_DEG)}), a hue in "
                "[0, 360) deg or a saturated #RRGGBB"
            )
        hues.append(hue)
    return tuple(hues)  # type: ignore[return-value]


def rgb_hue_deg(rgb: Sequence[int]) -> float:
    """Hue [deg, 0..360) of an RGB triple (0 for a grey)."""
    r, g, b = (int(v) for v in rgb)
    hi, lo = max(r, g, b), min(r, g, b)
    if hi == lo:
        return 0.0
    d = float(hi - lo)
    if hi == r:
        h = ((g - b) / d) % 6.0
    elif hi == g:
        h = (b - r) / d + 2.0
    else:
        h = (r - g) / d + 4.0
    return (60.0 * h) % 360.0


def _hue_of(item: Any) -> float | None:
    if isinstance(item, int | float):
        value = float(item)
        return value if 0.0 <= value < 360.0 else None
    text = str(item).strip().lower()
    if text in COLOR_HUES_DEG:
        return COLOR_HUES_DEG[text]
    if text.startswith("#") and len(text) == 7:
        try:
            r, g, b = (int(text[i : i + 2], 16) for i in (1, 3, 5))
        except ValueError:
            return None
        if max(r, g, b) - min(r, g, b) < 64:
            return None  # too grey to segment by hue
        return rgb_hue_deg((r, g, b))
    try:
        value = float(text)
    except ValueError:
        return None
    return value if 0.0 <= value < 360.0 else None


#: Marker types a machine file's ``[markers] type`` may name.
MARKER_TYPES = ("color", "aruco")
#: Default printed side [mm] of a fiducial (its black square, border included).
DEFAULT_FIDUCIAL_SIZE_MM = 30.0


@dataclass(frozen=True)
class FiducialMarkers:
    """Printed fiducial markers at P0, P1, P2 instead of colour discs: OpenCV ArUco or
    AprilTag dictionaries (``cv2.aruco``), drawn by the renderer and found by id.

    Arguments:
        dictionary: a ``cv2.aruco`` predefined dictionary name, e.g. ``"DICT_4X4_50"`` or
            ``"DICT_APRILTAG_36h11"``.
        size_mm: side [mm] of the black square (border bits included); a white quiet zone
            one cell wide surrounds it.
        ids: the marker ids at P0, P1, P2 (distinct, within the dictionary).

    Orientation as mounted: P0's marker is on the ground (upright in the image), P1's turns
    with the crank (its x axis along P0 -> P1), P2's with the rocker (along B -> P2).
    """

    dictionary: str = "DICT_4X4_50"
    size_mm: float = DEFAULT_FIDUCIAL_SIZE_MM
    ids: tuple[int, int, int] = (0, 1, 2)

    def __post_init__(self) -> None:
        import cv2

        name = str(self.dictionary)
        if not name.startswith("DICT_") or not hasattr(cv2.aruco, name):
            known = [d for d in dir(cv2.aruco) if d.startswith("DICT_")]
            raise ValueError(
                f"marker dictionary {name!r} is not an OpenCV aruco dictionary; e.g. "
                f"{', '.join(known[:4])}, DICT_APRILTAG_36h11"
            )
        size = self.size_mm
        if isinstance(size, bool) or not isinstance(size, int | float) or not 0 < size <= 1000:
            raise ValueError(f"marker size_mm={size!r} must be a size in (0, 1000] mm")
        object.__setattr__(self, "size_mm", float(size))
        try:
            ids = tuple(int(i) for i in self.ids)
        except (TypeError, ValueError):
            raise ValueError(f"marker ids={self.ids!r} must be three integers") from None
        count = self.aruco_dictionary().bytesList.shape[0]
        if len(ids) != 3 or len(set(ids)) != 3 or not all(0 <= i < count for i in ids):
            raise ValueError(
                f"marker ids={self.ids!r} must be three distinct ids in [0, {count}) of {name}"
            )
        object.__setattr__(self, "ids", ids)

    def aruco_dictionary(self):
        import cv2

        return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))

    @property
    def bits(self) -> int:
        """Cells across the marker's data area (4 for a 4x4 dictionary)."""
        return int(self.aruco_dictionary().markerSize)

    def to_dict(self) -> dict[str, Any]:
        return {"type": "aruco", "dictionary": self.dictionary, "size_mm": self.size_mm,
                "ids": list(self.ids)}  # fmt: skip
