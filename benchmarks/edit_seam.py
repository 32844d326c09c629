"""An edit's seam at its mask's edge, against the kept region's own texture.

    python benchmarks/edit_seam.py [MODEL] [--seeds 3]

The example scene's Pillar edit (the bottom half of the Stone material regenerated as "mossy green
stone") with each seed, made with the edge blending (model/blending.py) and without it. Figure, for
each regenerated map: the mean |difference| between neighbouring pixels across the mask's
edge, over the same between neighbouring kept pixels (the kept texture's own level), per pixel and
over 4 px cells (where a tone step spread over a few pixels shows), and the strongest straight line
of the tiled map (`line_figure`: a seam inside the blend band or at the wrap edge, which the first
two do not see). Target: at most 1.2. Also checks that the kept pixels are the source's exactly. Writes each diffuse, tiled
2x2, to /tmp/edit_seam_<mode>_<seed>.png to look at.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from matfuse_usd.model import blending, pipeline as pipeline_module  # noqa: E402
from matfuse_usd.model.pipeline import MatFusePipeline  # noqa: E402
from matfuse_usd.request import read_inputs  # noqa: E402
from matfuse_usd.textures import write_image  # noqa: E402
from matfuse_usd.usd.reader import read_requests  # noqa: E402
from matfuse_usd.usd.scene import open_scene  # noqa: E402


def coarse_seam_figure(image: np.ndarray, region: np.ndarray, scale: int = 4) -> float:
    """seam_figure over `scale`-pixel cells (area means): a step in tone, spread by a feather over a
    few pixels, shows here though neighbouring pixels differ little."""
    import cv2
    size = (image.shape[1] // scale, image.shape[0] // scale)
    small = cv2.resize(image, size, interpolation=cv2.INTER_AREA).reshape(size[1], size[0], -1)
    return seam_figure(small, cv2.resize(region, size, interpolation=cv2.INTER_AREA))


def seam_figure(image: np.ndarray, region: np.ndarray) -> float:
    """Mean |difference| of neighbours across the region's edge over that of kept neighbours."""
    inside = region > 0.5
    across, kept = [], []
    for axis in (0, 1):
        a, b = (np.take(image, range(0, image.shape[axis] - 1), axis), np.take(image, range(1, image.shape[axis]), axis))
        ia, ib = (np.take(inside, range(0, inside.shape[axis] - 1), axis), np.take(inside, range(1, inside.shape[axis]), axis))
        diff = np.abs(a - b).mean(axis=2)
        across.append(diff[ia != ib])
        kept.append(diff[~ia & ~ib])
    return float(np.concatenate(across).mean() / max(np.concatenate(kept).mean(), 1e-9))


def line_figure(image: np.ndarray, kept: np.ndarray) -> float:
    """A straight seam anywhere, the wrap line included: the largest mean |difference| between
    neighbouring rows (or columns) of the tiled map where the edit reaches, over the largest between
    kept rows (columns), the source texture's own strongest line. A band that blends raggedly adds
    no line that stands out: 1 or less."""
    worst = 0.0
    for axis in (0, 1):
        lines = np.abs(np.roll(image, -1, axis) - image).mean(axis=(1 - axis, 2))  # line i vs i + 1, wrapping
        kept_lines = np.roll(kept, -1, axis).all(axis=1 - axis) & kept.all(axis=1 - axis)
        if kept_lines.any() and not kept_lines.all():
            worst = max(worst, float(lines[~kept_lines].max() / max(lines[kept_lines].max(), 1e-9)))
    return worst


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model", nargs="?", default="default")
    parser.add_argument("--seeds", type=int, default=3)
    args = parser.parse_args()
    stage = open_scene(REPO / "examples" / "scene.usda")
    edit = next(r for r in read_requests(stage).requests if r.prim_path == "/World/Pillar")
    inputs = read_inputs(edit)
    region = pipeline_module._mask(inputs.edit_mask, edit.resolution)
    pipe = MatFusePipeline.from_pretrained(args.model, device="cpu")
    real_offset = blending.edge_offset
    rows = {}
    for mode in ("blended", "not blended"):
        blending.edge_offset = real_offset if mode == "blended" else (lambda g, *a: np.zeros_like(g))
        for seed in range(args.seeds):
            request = dataclasses.replace(edit, seed=seed)
            maps = pipe(request, inputs, progress=False)
            kept = region < 0.5
            exact = all(np.array_equal(getattr(maps, n)[kept], getattr(inputs.edit_source, n)[kept])
                        for n in ("diffuse", "normal", "roughness", "specular"))
            rows.setdefault(mode, []).append([(seam_figure(getattr(maps, n), region),
                                               coarse_seam_figure(getattr(maps, n), region),
                                               line_figure(getattr(maps, n), kept)) for n in edit.edit_maps]
                                             + [exact])
            write_image(f"/tmp/edit_seam_{mode.replace(' ', '_')}_{seed}.png", np.tile(maps.diffuse, (2, 2, 1)))
    blending.edge_offset = real_offset
    print(f"{args.model}: the Pillar edit at {edit.resolution}^2, {args.seeds} seeds; seam across the mask's edge / "
          f"the kept texture's own (<= 1.2)")
    worst = 0.0
    for mode, values in rows.items():
        figures = "  ".join(f"{name} {np.mean([v[i][0] for v in values]):.2f} (over 4 px cells "
                            f"{np.mean([v[i][1] for v in values]):.2f}; strongest line, wrap included "
                            f"{np.mean([v[i][2] for v in values]):.2f})" for i, name in enumerate(edit.edit_maps))
        print(f"  {mode:12s} {figures}   kept pixels exact: {all(v[-1] for v in values)}")
        if mode == "blended":
            worst = max(max(np.mean([v[i][k] for v in values]) for k in (0, 1, 2)) for i in range(len(edit.edit_maps)))
    return 0 if worst <= 1.2 else 1


if __name__ == "__main__":
    sys.exit(main())
