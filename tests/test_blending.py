"""An edit's composite (model/blending.py): kept pixels exact, the regenerated ones meeting them."""

import numpy as np

from matfuse_usd.maps import MaterialMaps
from matfuse_usd.model.blending import composite


def test_a_regenerated_region_meets_the_kept_pixels_at_its_edge_and_keeps_its_colour_inside():
    """The composite of an edit: kept pixels exact; along the mask's edge the regenerated pixels take
    on the kept ones' tone (no step), deep inside they keep the colour they were made with."""
    rng = np.random.default_rng(0)
    size = 128
    region = np.zeros((size, size), np.float32)
    region[size // 2:] = 1  # the bottom half regenerated
    flat = lambda v: np.full((size, size, 3), v, np.float32)  # noqa: E731
    source = MaterialMaps(diffuse=flat(0.3) + rng.normal(0, 0.02, (size, size, 3)).astype(np.float32),
                          normal=flat((0.5, 0.5, 1.0)), roughness=flat(0.5)[..., :1], specular=flat(0.2))
    made = source.replace(diffuse=flat(0.7) + rng.normal(0, 0.02, (size, size, 3)).astype(np.float32))
    out = composite(made, source, {"diffuse": region}, tileable=False)
    kept = region < 0.5
    assert np.array_equal(out.diffuse[kept], source.diffuse[kept])
    edge_step = abs(out.diffuse[size // 2:size // 2 + 2].mean() - source.diffuse[size // 2 - 2:size // 2].mean())
    assert edge_step < 0.03, edge_step
    assert abs(out.diffuse[size - 20:size - 4].mean() - 0.7) < 0.03  # the new colour, away from the edge
    # A tileable map's region also meets the kept pixels across the wrap edge (its last row touches
    # row 0 when tiled); a clamped map's last row is the map's edge, not the region's.
    tiled = composite(made, source, {"diffuse": region}, tileable=True)
    assert np.array_equal(tiled.diffuse[kept], source.diffuse[kept])
    assert abs(tiled.diffuse[-1].mean() - source.diffuse[0].mean()) < 0.03
    assert abs(out.diffuse[-1].mean() - 0.7) < 0.03
    assert abs(tiled.diffuse[size * 3 // 4].mean() - 0.7) < 0.03  # the middle of the region keeps its colour
