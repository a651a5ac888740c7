"""Text as 2D outlines (shapely) from the single-stroke glyphs in strokes.yaml, for engraved/raised lettering."""
import functools
from pathlib import Path

import yaml
from shapely import affinity
from shapely.geometry import LineString
from shapely.ops import unary_union

from tacsim.errors import UserError

STROKES_FILE = Path(__file__).with_name("strokes.yaml")
CELL_W, CELL_H = 4.0, 6.0  # glyph cell of strokes.yaml


@functools.lru_cache(maxsize=None)
def glyphs():
    with open(STROKES_FILE) as f:
        return {str(k): v for k, v in yaml.safe_load(f).items()}


def text_outline(text, height, stroke, spacing=0.35, where="text"):
    """Outline of `text` (letters `height` mm tall, strokes `stroke` mm wide), centred on the origin.

    The glyph's "up" is mapped to -y: the sensor image has y pointing down, so text pressed by an unrotated
    probe reads upright and left-to-right in the image.
    """
    table = glyphs()
    scale = height / CELL_H
    pieces, x_cursor = [], 0.0
    for ch in str(text).upper():
        if ch == " ":
            x_cursor += (CELL_W + CELL_W * spacing) * scale
            continue
        if ch not in table:
            raise UserError(f"{where}: character {ch!r} has no glyph; allowed: {''.join(sorted(table))} and space "
                            f"(add glyphs to {STROKES_FILE})")
        for line in table[ch]:
            pts = [(x_cursor + px * scale, py * scale) for px, py in line]
            pieces.append(LineString(pts).buffer(stroke / 2.0, quad_segs=6))
        x_cursor += (CELL_W + CELL_W * spacing) * scale
    if not pieces:
        raise UserError(f"{where}: empty text")
    shape = unary_union(pieces)
    minx, miny, maxx, maxy = shape.bounds
    shape = affinity.translate(shape, -(minx + maxx) / 2.0, -(miny + maxy) / 2.0)
    return affinity.scale(shape, 1.0, -1.0, origin=(0, 0))
