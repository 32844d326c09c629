"""Photo -> material on real scans, against the guesses a studio would otherwise make.

    python benchmarks/photo_material.py [--folds RUNS] [--real-pbr FOLDER] [--scans FOLDER]
                                        [--image-prompts MODEL]

1. `--folds RUNS`: the map estimator on real-pbr folds it never saw. RUNS/fold{K}/model is the
   estimator trained with `--hold-out K/N` (N: `--fold-count`, 4) (lab/train/estimator.py); each held-out material's colour
   map is the photo, its own normal and roughness the answer (lab/evaluate_estimator.py). Baselines:
   a flat normal, the luminance-height normal at the one strength best on the fold's training
   scans, one roughness for all (the training scans' mean). Targets: median normal error <= 0.8x
   the better normal baseline, median roughness RMSE <= 0.8x the constant's.
2. The three official scans (fixtures/real-materials) through the pipeline as a photo material
   (the shipped estimator), against the same baselines (the roughness constant: each scan's own mean,
   the strictest), the diffuse kept exactly with tileable off.
3. Tileable on, every real-pbr colour map and scan: the border band's fine detail in the diffuse
   and the normal map (>= 0.7 of the interior's) and the wrap seam of every map (<= 1.2).
4. Seconds per 1K photo (the estimate and the seamless photo), the median of 5.
`--image-prompts MODEL` adds the image-prompt figures of the diffusion model (minutes per scan).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from benchmarks.photo_tiling import border_ratio  # noqa: E402
from matfuse_lab.data.real_pbr import family_folds, load_real_pbr  # noqa: E402
from matfuse_lab.evaluate import at_size, held_out_materials, real_materials, real_sketch  # noqa: E402
from matfuse_lab.evaluate_estimator import evaluate_estimator  # noqa: E402
from matfuse_lab.evaluate_reference import (fit_luminance_strength, image_prompt_figures,  # noqa: E402
                                               photo_figures)
from matfuse_usd.model.estimator import MapEstimator, shipped_estimator  # noqa: E402
from matfuse_usd.model.photo import estimated_maps  # noqa: E402
from matfuse_usd.model.pipeline import MatFusePipeline  # noqa: E402
from matfuse_usd.model.tiling import seam_ratio  # noqa: E402
from matfuse_usd.textures import read_colour_image, read_maps  # noqa: E402

FIXTURES = REPO.parent / "shared" / "fixtures"


def verdict(ok: bool) -> str:
    return "met" if ok else "MISSED"


def folds(runs: Path, real: list, count: int) -> bool:
    present = [k for k in range(count) if (runs / f"fold{k}" / "model").is_dir()]
    rows = []
    for k in present:
        folder = runs / f"fold{k}" / "model"
        held = set(family_folds(real, count)[k])
        report = evaluate_estimator(MapEstimator.load(folder), [m for m in real if m.name in held],
                                    [m for m in real if m.name not in held])
        rows += [dict(r, fold=k) for r in report["rows"]]
    print(f"map estimator on {len(rows)} real-pbr materials: folds {present} of {count} (each scored by the model "
          f"that never saw its family)\n{'material':34s} {'family':9s} normal deg: ours / flat / luminance   roughness: ours / constant")
    for r in rows:
        print(f"  {r['material'][:32]:32s} {r['family']:9s} {r['normal']:6.2f} / {r['flat']:6.2f} / "
              f"{r['luminance']:6.2f}   {r['roughness']:.3f} / {r['constant']:.3f}")
    print("per family (means)")
    for family in sorted({r["family"] for r in rows}):
        mine = [r for r in rows if r["family"] == family]
        mean = lambda key: np.mean([r[key] for r in mine])  # noqa: E731
        print(f"  {family:10s} {len(mine):2d}  normal {mean('normal'):6.2f} / {mean('flat'):6.2f} / "
              f"{mean('luminance'):6.2f}   roughness {mean('roughness'):.3f} / {mean('constant'):.3f}")
    normal = float(np.median([r["normal"] / min(r["flat"], r["luminance"]) for r in rows]))
    rough = float(np.median([r["roughness"] / max(r["constant"], 1e-6) for r in rows]))
    print(f"median normal error / the better baseline {normal:.3f}: {verdict(normal <= 0.8)} (<= 0.8); "
          f"median roughness RMSE / one constant {rough:.3f}: {verdict(rough <= 0.8)} (<= 0.8)\n")
    return normal <= 0.8 and rough <= 0.8


def scans(folder: Path, pipe: MatFusePipeline) -> bool:
    native = pipe.model.config.resolution
    strength = fit_luminance_strength([m.maps for m in held_out_materials(24, native)])
    names = real_materials(str(folder))
    materials = [read_maps(f) for f in names]
    rows = photo_figures(pipe, materials, strength)
    print(f"official scans as photo materials ({'estimator' if pipe.estimator else 'generated'}; luminance strength "
          f"{strength:g}, fitted on procedural materials)")
    ok = True
    for name, row in zip(names, rows):
        best = min(row["normal_angular_error_flat"], row["normal_angular_error_luminance"])
        normal_ok = row["normal_angular_error"] <= 0.8 * best
        rough_ok = row["roughness_rmse"] <= 0.8 * row["roughness_rmse_constant"]
        ok &= normal_ok and rough_ok and row["diffuse_kept_exactly"]
        print(f"  {name.name:16s} normal {row['normal_angular_error']:6.2f} / {row['normal_angular_error_flat']:6.2f} /"
              f" {row['normal_angular_error_luminance']:6.2f} <= 0.8 x {best:.2f}: {verdict(normal_ok):6s}  roughness "
              f"{row['roughness_rmse']:.3f} / {row['roughness_rmse_constant']:.3f}: {verdict(rough_ok):6s}  "
              f"diffuse kept exactly: {verdict(row['diffuse_kept_exactly'])}")
    print()
    return ok


def tiling(photos: list[Path], estimator: MapEstimator) -> bool:
    detail, seams = [], []
    for path in photos:
        photo = read_colour_image(path)
        maps = estimated_maps(estimator, photo, photo.shape[0], tileable=True)
        detail.append((border_ratio(maps.diffuse), border_ratio(maps.normal)))
        seams.append(max(seam_ratio(arr) for _, arr in maps.items()))
    diffuse, normal = np.median(detail, axis=0)
    worst = float(np.median(seams))
    print(f"tileable on, {len(photos)} photos: border detail diffuse {diffuse:.2f}, normal {normal:.2f}: "
          f"{verdict(min(diffuse, normal) >= 0.7)} (>= 0.7); median of the worst map's seam {worst:.2f}: "
          f"{verdict(worst <= 1.2)} (<= 1.2)")
    return min(diffuse, normal) >= 0.7 and worst <= 1.2


def speed(estimator: MapEstimator, runs: int = 5) -> None:
    photo = read_colour_image(FIXTURES / "real-materials" / "castle_brick" / "diffuse.png")
    photo = np.tile(photo, (-(-1024 // photo.shape[0]),) * 2 + (1,))[:1024, :1024]
    seconds = []
    for _ in range(runs + 1):  # the first warms the allocator
        start = time.perf_counter()
        estimated_maps(estimator, photo, 1024, tileable=True)
        seconds.append(time.perf_counter() - start)
    print(f"1K photo -> maps: median {np.median(seconds[1:]):.2f} s of {runs} (min {min(seconds[1:]):.2f}, "
          f"max {max(seconds[1:]):.2f})")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--folds", help="folder of fold*/model estimators, each trained with its fold held out")
    parser.add_argument("--fold-count", type=int, default=4, help="N of the folds' --hold-out K/N")
    parser.add_argument("--real-pbr", default=str(FIXTURES / "real-pbr"))
    parser.add_argument("--scans", default=str(FIXTURES / "real-materials"))
    parser.add_argument("--estimator", help="an estimator folder (default: the shipped one)")
    parser.add_argument("--image-prompts", metavar="MODEL", help="also the image-prompt figures of this model")
    args = parser.parse_args()
    estimator = MapEstimator.load(args.estimator) if args.estimator else shipped_estimator()
    if estimator is None:
        print("no estimator: the package ships none and --estimator names none")
        return 1
    ok = folds(Path(args.folds), load_real_pbr(args.real_pbr), args.fold_count) if args.folds else True
    pipe = MatFusePipeline.from_pretrained("default", device="cpu", estimator=estimator)
    ok &= scans(Path(args.scans), pipe)
    ok &= tiling(sorted(Path(args.real_pbr).glob("*/color.png")) + sorted(Path(args.scans).glob("*/diffuse.png")),
                 estimator)
    speed(estimator)
    if args.image_prompts:
        image_pipe = MatFusePipeline.from_pretrained(args.image_prompts, device="cpu")
        folders = real_materials(args.scans)
        materials = [at_size(read_maps(f), image_pipe.model.config.resolution) for f in folders]
        image = image_prompt_figures(image_pipe, materials, [real_sketch(f, m) for f, m in zip(folders, materials)])
        print(f"image prompt palette dE (full / embedding / none) {image['palette_delta_e_full']:.1f} / "
              f"{image['palette_delta_e_embedding']:.1f} / {image['palette_delta_e_unconditional']:.1f}; edge F1 "
              f"{image['sketch_edge_f1_full']:.3f} / {image['sketch_edge_f1_embedding']:.3f} / "
              f"{image['sketch_edge_f1_unconditional']:.3f}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
