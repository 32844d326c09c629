"""Procedural material families. Each takes (rng, size) and returns a `Surface` (see `surface.py`).

26 families in five groups, each with its own caption noun; dielectrics keep a specular near F0
0.04 and metals reflect their colour, as real materials do.
"""

from . import ground, masonry, metal, textile, wood
from .surface import DIELECTRIC_SPECULAR, Surface

FAMILIES = {f.__name__: f for f in (
    masonry.bricks, masonry.square_tiles, masonry.hex_tiles, wood.wood_planks, masonry.marble,
    masonry.cobblestones, metal.metal_plates, textile.woven_fabric, textile.leather, ground.soil_gravel,
    masonry.plaster_concrete,
    # Added with the real-material statistics; the eleven above came first and keep their order.
    masonry.roof_tiles, masonry.terrazzo, masonry.glazed_ceramic, masonry.asphalt, wood.parquet, wood.bark,
    metal.corrugated_metal, metal.painted_metal, metal.rusted_metal, textile.carpet, textile.velvet,
    ground.sand, ground.grass, ground.moss, ground.rock_face,
)}

__all__ = ["DIELECTRIC_SPECULAR", "FAMILIES", "Surface"]
