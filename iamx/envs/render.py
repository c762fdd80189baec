"""A picture of one game from its raw planes, for `render()` in gymnasium's `rgb_array` mode.

Drawn with numpy alone (no fonts, no display): each cell is a square; walls are dark; a unit is
a shape filled by its type, with a border in its owner's colour (agent blue, opponent red); a
Resource's size follows its remaining amount; a unit with an assignment has a white dot; a worker
carrying resources has a green dot.
"""

from __future__ import annotations

import numpy as np

CELL = 32
TYPE_COLOURS = np.array(
    [
        (60, 170, 60),  # Resource
        (200, 200, 200),  # Base
        (150, 110, 60),  # Barracks
        (230, 200, 50),  # Worker
        (240, 140, 40),  # Light
        (140, 60, 160),  # Heavy
        (60, 190, 200),  # Ranged
    ],
    np.uint8,
)
OWNER_COLOURS = {1: (40, 90, 230), 2: (220, 40, 40)}
BACKGROUND, GRID, WALL = (25, 25, 30), (55, 55, 65), (90, 90, 90)


def render_frame(raw: np.ndarray, terrain: np.ndarray, cell: int = CELL) -> np.ndarray:
    """RGB image (H*cell, W*cell, 3) uint8 of raw planes (5, H, W) and terrain (H, W)."""
    _, H, W = raw.shape
    img = np.empty((H * cell, W * cell, 3), np.uint8)
    img[:] = BACKGROUND
    img[::cell, :] = GRID
    img[:, ::cell] = GRID
    yy, xx = np.mgrid[0:cell, 0:cell]
    centre = (cell - 1) / 2
    disk = (yy - centre) ** 2 + (xx - centre) ** 2
    for y in range(H):
        for x in range(W):
            patch = img[y * cell : (y + 1) * cell, x * cell : (x + 1) * cell]
            if terrain[y, x]:
                patch[1:, 1:] = WALL
                continue
            utype = int(raw[3, y, x]) - 1
            if utype < 0:
                continue
            colour = TYPE_COLOURS[utype]
            if utype == 0:  # Resource: a disk that shrinks as the pile empties
                radius = cell * (0.2 + 0.25 * min(int(raw[1, y, x]), 20) / 20)
                patch[disk <= radius**2] = colour
                continue
            m = 3 if utype in (1, 2) else 7  # buildings fill the cell, mobile units less
            patch[m:-m, m:-m] = OWNER_COLOURS.get(int(raw[2, y, x]), (128, 128, 128))
            patch[m + 3 : -m - 3, m + 3 : -m - 3] = colour
            if raw[4, y, x]:
                patch[disk <= (cell * 0.1) ** 2] = (255, 255, 255)
            if utype == 3 and raw[1, y, x] > 0:
                patch[m + 4 : m + 9, m + 4 : m + 9] = TYPE_COLOURS[0]
    return img
