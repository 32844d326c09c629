"""Why a VQ's real palette figure moves: per real material, the palette delta E of the VQ round
trip (what `python -m matfuse_lab eval --real` reports as palette_delta_e_vq_round_trip), the diffuse's mean
Lab colour and its lightness and chroma spread before and after the round trip, and the two
extracted palettes in Lab. A palette figure can change while the mean colour holds: the greedy
10-delta-E clustering of `extract_palette` puts its clusters elsewhere when the lightness spread
changes.

    python benchmarks/real_palette.py RUN_OR_MODEL [--real ../shared/fixtures/real-materials]
"""

import numpy as np
from skimage.color import rgb2lab
from vq_arguments import parse_vq_arguments

from matfuse_usd.palette_sketch import extract_palette
from matfuse_lab.evaluate import at_size, round_trip, palette_delta_e, real_materials
from matfuse_usd.textures import read_maps

args, vq = parse_vq_arguments(__doc__.splitlines()[0])


def spread(lab: np.ndarray) -> str:
    """(H, W, 3) Lab -> mean L a b, lightness std and chroma std, as one line."""
    mean = " ".join(f"{v:5.1f}" for v in lab.reshape(-1, 3).mean(0))
    return f"Lab {mean}  L std {lab[..., 0].std():4.1f}  chroma std {np.hypot(lab[..., 1], lab[..., 2]).std():4.1f}"


def as_lab(palette: np.ndarray) -> str:
    return " ".join("(" + " ".join(f"{v:.0f}" for v in c) + ")" for c in rgb2lab(palette[None])[0])


for folder in real_materials(args.real):
    truth = at_size(read_maps(folder), 256)  # the eval's size for the shipped configs
    decoded = round_trip(vq, truth)
    palette = extract_palette(truth.diffuse)
    print(f"{folder.name}: round trip palette delta E {palette_delta_e(palette, decoded.diffuse):.1f}")
    print(f"  truth    {spread(rgb2lab(np.clip(truth.diffuse, 0, 1)))}")
    print(f"  decoded  {spread(rgb2lab(np.clip(decoded.diffuse, 0, 1)))}")
    print(f"  palette, truth    {as_lab(palette)}")
    print(f"  palette, decoded  {as_lab(extract_palette(decoded.diffuse))}")
