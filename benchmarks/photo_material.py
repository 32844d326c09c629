"""Photo -> material and image prompts on real materials, against the baselines a studio would use.

    python benchmarks/photo_material.py [MODEL] [--real FOLDER] [--seeds 3] [--sizes 256,512]

Each real material's diffuse map is the photo (and, for image prompts, the reference). Prints per
material the generated normal's mean angular error and the roughness RMSE against the scan's own,
beside a flat normal, a luminance-height normal (its one strength fitted on held-out procedural
materials, never on the scans) and the scan's own mean roughness; then the image-prompt figures.
Every target is printed met or missed. Larger sizes resample the 256^2 scans (as a larger photo).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from matfuse_usd.lab.evaluate import _at_size, held_out_materials, real_materials, real_sketch  # noqa: E402
from matfuse_usd.lab.evaluate_reference import (fit_luminance_strength, image_prompt_figures,  # noqa: E402
                                            photo_figures, photo_route_figures)
from matfuse_usd.model.pipeline import MatFusePipeline  # noqa: E402
from matfuse_usd.textures import read_maps  # noqa: E402


def verdict(ok: bool) -> str:
    return "met" if ok else "MISSED"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model", nargs="?", default="default")
    parser.add_argument("--real", default=str(REPO.parent / "shared" / "fixtures" / "real-materials"))
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--sizes", default="256,512")
    parser.add_argument("--steps", type=int, default=None, help="sampling steps (default: the request default)")
    parser.add_argument("--routes", action="store_true",
                        help="also compare, at each size above the native one, the full-size pass with the "
                             "native pass plus the detail path")
    parser.add_argument("--json", help="also write the figures here")
    args = parser.parse_args()
    settings = {"steps": args.steps} if args.steps else {}

    pipe = MatFusePipeline.from_pretrained(args.model, device="cpu")
    native = pipe.model.config.resolution
    strength = fit_luminance_strength([m.maps for m in held_out_materials(24, native)])
    folders = real_materials(args.real)
    materials = [_at_size(read_maps(f), native) for f in folders]
    print(f"model {args.model}; luminance-height strength {strength:g} (fitted on 24 procedural materials); "
          f"{args.seeds} seeds")
    report, all_met = {"strength": strength, "photo": {}}, True
    for size in (int(s) for s in args.sizes.split(",")):
        rows = photo_figures(pipe, materials, strength, seeds=args.seeds, size=size, **settings)
        report["photo"][size] = dict(zip([f.name for f in folders], rows))
        print(f"\nphoto material at {size}^2        normal error (deg): ours / flat / luminance    "
              f"roughness RMSE: ours / constant    VQ round trip of the scan (a ceiling): normal, roughness")
        for folder, row in zip(folders, rows):
            best = min(row["normal_angular_error_flat"], row["normal_angular_error_luminance"])
            normal_ok = row["normal_angular_error"] <= 0.8 * best
            rough_ok = row["roughness_rmse"] <= row["roughness_rmse_constant"]
            all_met &= normal_ok and rough_ok and row["diffuse_kept_exactly"]
            print(f"  {folder.name:16s} {row['normal_angular_error']:6.2f} / {row['normal_angular_error_flat']:6.2f}"
                  f" / {row['normal_angular_error_luminance']:6.2f}  <= 0.8 x {best:.2f}: {verdict(normal_ok):6s}"
                  f"   {row['roughness_rmse']:.4f} / {row['roughness_rmse_constant']:.4f}: {verdict(rough_ok):6s}"
                  f"   diffuse kept exactly: {verdict(row['diffuse_kept_exactly'])}"
                  f"   {row['normal_angular_error_vq_round_trip']:.2f}, {row['roughness_rmse_vq_round_trip']:.4f}")
        if args.routes and size > native:
            routes = photo_route_figures(pipe, materials, size, seeds=args.seeds, **settings)
            report.setdefault("routes", {})[size] = dict(zip([f.name for f in folders], routes))
            print(f"  route at {size}^2: full-size pass / native pass + detail path (against the scan resampled)")
            for folder, row in zip(folders, routes):
                print(f"  {folder.name:16s} normal error {row['normal_angular_error_full']:6.2f} / "
                      f"{row['normal_angular_error_native']:6.2f}   roughness RMSE {row['roughness_rmse_full']:.4f} / "
                      f"{row['roughness_rmse_native']:.4f}   seconds {row['seconds_full']:.1f} / "
                      f"{row['seconds_native']:.1f}")
    sketches = [real_sketch(f, m) for f, m in zip(folders, materials)]
    image = image_prompt_figures(pipe, materials, sketches, seeds=args.seeds, **settings)
    report["image_prompt"] = image
    palette_ok = image["palette_delta_e_full"] <= 12
    sketch_ok = image["sketch_edge_f1_full"] >= 2 * image["sketch_edge_f1_unconditional"]
    all_met &= palette_ok and sketch_ok
    print(f"\nimage prompt (mode full / embedding / no image), mean of {len(folders)} x {args.seeds}")
    print(f"  palette dE {image['palette_delta_e_full']:.1f} / {image['palette_delta_e_embedding']:.1f} / "
          f"{image['palette_delta_e_unconditional']:.1f}   <= 12: {verdict(palette_ok)}")
    print(f"  edge F1    {image['sketch_edge_f1_full']:.3f} / {image['sketch_edge_f1_embedding']:.3f} / "
          f"{image['sketch_edge_f1_unconditional']:.3f} >= 2 x no image: {verdict(sketch_ok)}")
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1) + "\n")
    return 0 if all_met else 1


if __name__ == "__main__":
    sys.exit(main())
