"""The colours the console's GUI and its recordings share, so one object or grasp looks the same in both.

Objects are coloured by their *track* id through :func:`colour_for_object`: proposals are
re-numbered in every frame, so the console's tracker (``console.tracking``) gives each object a
persistent id that survives new frames and picks, and the overlay, the 3D boxes, the grasp list, the
segment-coloured cloud and the Rerun recording (through one annotation context) all colour that
object alike. Grasps are coloured by score through :func:`grasp_score_colour`. The fixtures (table,
tray) are drawn in the colours the simulator renders them in, so the 3D view matches the camera.

Colours are 8-bit RGB. Numpy only: every layer may import this.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

RGB = tuple[int, int, int]

OBJECT_COLOURS: npt.NDArray[np.uint8] = np.array(
    [
        [230, 25, 75], [60, 180, 75], [255, 225, 25], [0, 130, 200], [245, 130, 48], [145, 30, 180],
        [70, 240, 240], [240, 50, 230], [210, 245, 60], [250, 190, 212], [0, 128, 128], [220, 190, 255],
        [170, 110, 40], [255, 250, 200], [128, 0, 0], [170, 255, 195], [128, 128, 0], [255, 215, 180],
    ],
    dtype=np.uint8,
)
"""Distinct colours, cycled by object id."""
OBJECT_COLOURS.flags.writeable = False

BACKGROUND_COLOUR: RGB = (128, 128, 128)
"""Points that belong to no object (table, background): negative ids."""
REFUSED_COLOUR: RGB = (220, 40, 40)
"""A grasp that must not be executed."""
CHOSEN_GRASP_COLOUR: RGB = (255, 220, 0)
"""The grasp the operator chose, drawn over the candidates in the recording."""
SELECTED_OBJECT_COLOUR: RGB = (255, 255, 255)
"""The outline of the selected detection (image overlay and 3D box), over its own colour."""
TRAY_COLOUR: RGB = (140, 184, 217)
"""The tray, as the sim renders it (steel blue, outside the object palette)."""
ARM_SILHOUETTE_COLOUR: RGB = (0, 255, 255)
"""The arm's silhouette over the camera image (a calibration check): cyan, unlike the grey arm and the
table, so its outline shows against both."""
TABLE_COLOUR: RGB = (184, 158, 122)
"""The table top, as the sim renders it (light wood)."""
FRUSTUM_COLOUR: RGB = (90, 90, 90)
"""The camera frustum's thin lines."""


def colour_for_object(object_id: int) -> RGB:
    """The colour of one object (or segment) id; the background colour for negative ids."""
    if object_id < 0:
        return BACKGROUND_COLOUR
    r, g, b = OBJECT_COLOURS[object_id % len(OBJECT_COLOURS)]
    return int(r), int(g), int(b)


def palette_size() -> int:
    """How many distinct object colours there are before :func:`colour_for_object` repeats."""
    return len(OBJECT_COLOURS)


def colours_for_objects(object_ids: npt.ArrayLike) -> npt.NDArray[np.uint8]:
    """(N,) ids -> (N, 3) uint8 colours, the same as :func:`colour_for_object` per id."""
    ids = np.asarray(object_ids, dtype=np.int64).reshape(-1)
    colours = OBJECT_COLOURS[np.mod(ids, len(OBJECT_COLOURS))]
    colours[ids < 0] = BACKGROUND_COLOUR
    return colours


def grasp_score_colour(score: float, *, valid: bool = True) -> RGB:
    """Refused: red. Valid: from amber (score 0) to green (score 1)."""
    if not valid:
        return REFUSED_COLOUR
    s = float(np.clip(score, 0.0, 1.0))
    return round(255 * (1.0 - s)), round(160 + 60 * s), 40
