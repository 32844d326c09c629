"""High resolution: what a 2048^2 material costs, whether it has fine detail, whether it tiles.

    python benchmarks/highres.py [--size 2048] [--seeds 2] [--families brick bark stone wood] [--model default]
    python benchmarks/highres.py --speed [--sizes 1024 2048 4096] [--runs 3] [--runs-large 1]
    python benchmarks/highres.py --detail-time [--reference TREE] [--reference-steps 12] [--runs 3]

Shipped model, 2 threads, tileable requests of extent 1 (the 256^2 material at more texels), every
run its own process. The default run generates each real family's prompt at `--size` and prints,
beside the same figures of the real scans of that family (fixtures/real-pbr, 512^2, against their
own 64^2 downsample: the same 8x):
- consistency: the diffuse box-downsampled to 256^2 against the 256^2 material (RMSE <= 0.06);
- detail: the finest octave's energy (mean square of the difference of Gaussians at 1 and 2 px) of
  each map over that of the 256^2 material upsampled bicubically (target >= 1.5), and the mean
  gradient magnitude's ratio, an amplitude, beside it;
- wrap seam: the jump across the wrap lines over that across the interior lines, a line's jump
  being its mean |difference| over that of the lines 1 and 2 px either side (about 1 on any smooth
  map: what a seam adds is a jump in one line; a mortar line on the wrap edge is no seam). Target
  <= 1: the wrap no stronger than the interior, mean over maps and seeds.
`--speed`: median seconds and peak RSS per size (peak RSS <= 4 GB at 2048^2, 6 GB at 4096^2).
`--detail-time`: the 512^2 detail pass alone (the time inside add_detail) at `--dtype` (auto: what
`generate` picks), median of `--runs` fresh processes, alternating with the same pass of the code
in `--reference` (a checkout, e.g. `git worktree add /tmp/reference 44ce93e`) run at
`--reference-steps`; target <= 1/3 of it. Beside the time, what the pass buys: the 512^2 maps'
fine-band energy over that of the 256^2 material (the same seed) upsampled bicubically.
"""

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

PROMPTS = {"brick": "red brick wall", "bark": "tree bark", "stone": "grey stone", "wood": "wooden planks",
           "concrete": "rough grey concrete", "marble": "white marble", "ground": "forest ground",
           "tiles": "ceramic floor tiles", "fabric": "woven fabric", "asphalt": "asphalt road"}
MAPS = ("diffuse", "normal", "roughness")
TARGET_RMSE, TARGET_BAND, TARGET_WRAP, TARGET_DETAIL_TIME = 0.06, 1.5, 1.0, 1 / 3
TARGET_RSS_GB = {2048: 4.0, 4096: 6.0}
SHARED = Path(os.environ.get("MATFUSE_SHARED", Path(__file__).resolve().parents[2] / "shared"))


def fine_band(image) -> float:
    """Energy of the finest octave: mean square of G(1 px) - G(2 px), over pixels and channels."""
    import numpy as np
    from scipy.ndimage import gaussian_filter
    img = np.asarray(image, np.float32)
    img = img if img.ndim == 3 else img[..., None]
    band = gaussian_filter(img, (1, 1, 0), mode="wrap") - gaussian_filter(img, (2, 2, 0), mode="wrap")
    return float((band ** 2).mean())


def gradient(image) -> float:
    """Mean gradient magnitude (central differences, per channel, averaged)."""
    import numpy as np
    gy, gx = np.gradient(np.asarray(image, np.float32), axis=(0, 1))
    return float(np.sqrt(gx * gx + gy * gy).mean())


def line_jumps(image):
    """(2, n): each pixel line's mean |difference| across it over the mean of the 4 lines 1 and 2 px
    either side, rows then columns; [:, 0] is the wrap edge."""
    import numpy as np
    img = np.asarray(image, np.float64)
    img = img if img.ndim == 3 else img[..., None]
    out = []
    for axis in (0, 1):
        d = np.abs(img - np.roll(img, 1, axis=axis)).mean(axis=(1 - axis, 2))
        around = sum(np.roll(d, k) for k in (-2, -1, 1, 2)) / 4
        out.append(d / np.maximum(around, 1e-12))
    return np.stack(out)


def wrap_seam(image) -> float:
    """The wrap lines' jump over the mean jump of the interior lines (3 px and more from the edge)."""
    jumps = line_jumps(image)
    return float(jumps[:, 0].mean() / jumps[:, 3:-2].mean())


def upscaled(image, size: int):
    import cv2
    import numpy as np
    up = cv2.resize(np.asarray(image, np.float32), (size, size), interpolation=cv2.INTER_CUBIC)
    return up.reshape((size, size) + np.shape(image)[2:])


def figures(final: dict, coarse: dict) -> dict:
    """Detail and seam figures of maps {name: (n, n, C)} against their coarse version upsampled."""
    size = next(iter(final.values())).shape[0]
    out = {}
    for name in MAPS:
        bicubic = upscaled(coarse[name], size)
        out[f"{name}_band"] = fine_band(final[name]) / max(fine_band(bicubic), 1e-20)
        out[f"{name}_gradient"] = gradient(final[name]) / max(gradient(bicubic), 1e-20)
        out[f"{name}_wrap"] = wrap_seam(final[name])
    return out


def real_references(family: str) -> list[dict]:
    """The figures of each real scan of `family` (512^2) against its own 64^2 area downsample."""
    import cv2

    from matfuse_lab.data.real_pbr import load_real_pbr
    out = []
    for m in load_real_pbr(SHARED / "fixtures" / "real-pbr"):
        if m.family == family and m.color.shape[0] == 512:
            maps = {"diffuse": m.color, "normal": m.normal * 0.5 + 0.5, "roughness": m.roughness}
            coarse = {k: cv2.resize(v, (64, 64), interpolation=cv2.INTER_AREA) for k, v in maps.items()}
            out.append(figures(maps, coarse))
    return out


def child(args) -> None:
    import torch

    from matfuse_usd.model.pipeline import MatFusePipeline
    from matfuse_usd.request import MaterialRequest
    torch.set_num_threads(2)
    pipe = MatFusePipeline.from_pretrained(args.model, device="cpu")
    request = MaterialRequest(prompt=args.prompt, seed=args.seed, resolution=args.size)
    start = time.perf_counter()
    final = pipe(request, progress=False)
    out = {"size": args.size, "seed": args.seed, "seconds": time.perf_counter() - start,
           "rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20}
    if args.quality:
        native = pipe.model.config.resolution
        preview = pipe(MaterialRequest(prompt=args.prompt, seed=args.seed, resolution=native), progress=False)
        f = args.size // native
        down = final.diffuse.reshape(native, f, native, f, 3).mean((1, 3))
        out["rmse"] = float(((down - preview.diffuse) ** 2).mean() ** 0.5)
        out.update(figures(dict(final.items()), dict(preview.items())))
    print(json.dumps(out))


def detail_child(args) -> None:
    """The 512^2 detail pass's seconds, with whichever matfuse_usd is first on the path."""
    import torch

    import matfuse_usd.model.pipeline as pipeline
    from matfuse_usd.request import MaterialRequest
    torch.set_num_threads(2)
    pipe = pipeline.MatFusePipeline.from_pretrained(args.model, device="cpu", dtype=args.dtype)
    seconds, add_detail = [], pipeline.add_detail

    def timed(*a, **k):
        start = time.perf_counter()
        out = add_detail(*a, **k)
        seconds.append(time.perf_counter() - start)
        return out
    pipeline.add_detail = timed
    for seed in range(2):  # the first builds what a backend keeps (an ONNX graph); the second is timed
        final = pipe(MaterialRequest(prompt="red brick wall", seed=seed, resolution=512, steps=args.steps),
                     progress=False)
    preview = pipe(MaterialRequest(prompt="red brick wall", seed=seed, resolution=pipe.model.config.resolution,
                                   steps=args.steps), progress=False)
    bands = {k: v for k, v in figures(dict(final.items()), dict(preview.items())).items() if k.endswith("_band")}
    print(json.dumps({"seconds": seconds[-1], "source": pipeline.__file__, **bands}))


def run(command: list[str], env: dict | None = None) -> dict:
    done = subprocess.run([sys.executable, __file__, *command], capture_output=True, text=True, env=env)
    if done.returncode:
        raise SystemExit(f"{' '.join(command)} failed:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def verdict(ok: bool) -> str:
    return "met" if ok else "MISSED"


def quality(args) -> None:
    import numpy as np
    rows = []
    for family in args.families:
        runs = [run(["--child", "--quality", "--size", str(args.size), "--seed", str(seed), "--model", args.model,
                     "--prompt", PROMPTS[family]]) for seed in range(args.seeds)]
        print(json.dumps({"family": family, "runs": runs}), flush=True)
        rows.append((family, runs, real_references(family)))
    print(f"\n{args.model}, {args.size}^2 from 256^2, {args.seeds} seeds; in brackets the real scans of the family "
          "(512^2 against 64^2; median)\nfamily      RMSE    fine-band energy / bicubic: diffuse normal roughness   "
          "gradient / bicubic: diffuse normal roughness   wrap seam: diffuse normal roughness")
    bands, wraps = [], []
    for family, runs, real in rows:
        def mean(key, among=runs):
            return statistics.mean(r[key] for r in among)

        def median(key, among=real):
            return statistics.median(r[key] for r in among) if among else float("nan")
        cells = {kind: "  ".join(f"{mean(f'{m}_{kind}'):5.2f} ({median(f'{m}_{kind}'):5.2f})" for m in MAPS)
                 for kind in ("band", "gradient", "wrap")}
        print(f"{family:<11} {mean('rmse'):.4f}  {cells['band']}   {cells['gradient']}   {cells['wrap']}")
        bands += [mean(f"{m}_band") for m in MAPS]
        wraps += [mean(f"{m}_wrap") for m in MAPS]
    rmse = max(r["rmse"] for _, runs, _ in rows for r in runs)
    print(f"\nconsistency: worst RMSE {rmse:.4f} (target <= {TARGET_RMSE}: {verdict(rmse <= TARGET_RMSE)})")
    print(f"detail: the weakest map's fine-band energy {min(bands):.2f}x bicubic (target >= {TARGET_BAND}: "
          f"{verdict(min(bands) >= TARGET_BAND)})")
    print(f"wrap seam: {np.mean(wraps):.3f} of the interior, mean over families, maps and seeds; worst family's "
          f"map {max(wraps):.3f} (target <= {TARGET_WRAP:g}: {verdict(np.mean(wraps) <= TARGET_WRAP)})")


def speed(args) -> None:
    results = {}
    for size in args.sizes:
        runs = args.runs_large if size >= 4096 and args.runs_large else args.runs
        results[size] = [run(["--child", "--size", str(size), "--seed", str(seed), "--model", args.model,
                              "--prompt", PROMPTS[args.families[0]]]) for seed in range(runs)]
        print(json.dumps({"size": size, "runs": results[size]}), flush=True)
    print(f"\n{args.model}, '{PROMPTS[args.families[0]]}'\nsize   runs  seconds (median)  us per px  peak RSS GB (median)")
    per_pixel = {}
    for size, rs in results.items():
        seconds, rss = (statistics.median(r[k] for r in rs) for k in ("seconds", "rss_gb"))
        per_pixel[size] = seconds / size ** 2
        target = f"  (target <= {TARGET_RSS_GB[size]:g}: {verdict(rss <= TARGET_RSS_GB[size])})" \
            if size in TARGET_RSS_GB else ""
        print(f"{size:<6} {len(rs):<5} {seconds:<17.1f} {per_pixel[size] * 1e6:<10.1f} {rss:.2f}{target}")


def detail_time(args) -> None:
    runs, ours, theirs = [], [], []
    env = dict(os.environ, PYTHONPATH=str(Path(args.reference).resolve())) if args.reference else None
    common = ["--detail-child", "--model", args.model, "--dtype", args.dtype]
    for _ in range(args.runs):
        runs.append(run([*common, "--steps", str(args.steps)]))
        ours.append(runs[-1]["seconds"])
        if env:
            theirs.append(run([*common, "--steps", str(args.reference_steps)], env)["seconds"])
    print(f"\n512^2 detail pass, {args.model}, dtype {args.dtype}, median of {args.runs}: "
          f"{statistics.median(ours):.2f} s at {args.steps} steps ({', '.join(f'{s:.2f}' for s in ours)})")
    print("what it buys, the maps' fine-band energy over a bicubic upscale of the 256^2 material: "
          + ", ".join(f"{m} {runs[-1][f'{m}_band']:.2f}x" for m in MAPS))
    if theirs:
        ratio = statistics.median(ours) / statistics.median(theirs)
        print(f"{args.reference} at {args.reference_steps} steps: {statistics.median(theirs):.2f} s "
              f"({', '.join(f'{s:.2f}' for s in theirs)}); ratio {ratio:.2f} (target <= 1/3: "
              f"{verdict(ratio <= TARGET_DETAIL_TIME)})")


def main() -> None:
    from matfuse_usd.limits import DEFAULT_STEPS
    p = argparse.ArgumentParser()
    p.add_argument("--size", type=int, default=2048)
    p.add_argument("--seeds", type=int, default=2)
    p.add_argument("--families", nargs="+", default=["brick", "bark", "stone", "wood"], choices=sorted(PROMPTS))
    p.add_argument("--model", default="default")
    p.add_argument("--speed", action="store_true", help="seconds and peak RSS per size")
    p.add_argument("--sizes", type=int, nargs="+", default=[1024, 2048, 4096])
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--runs-large", type=int, help="runs at 4096^2 and above (default --runs)")
    p.add_argument("--detail-time", action="store_true", help="the 512^2 detail pass's time")
    p.add_argument("--reference", help="a checkout whose detail pass to time beside this one")
    p.add_argument("--steps", type=int, default=DEFAULT_STEPS)
    p.add_argument("--reference-steps", type=int, default=12)
    p.add_argument("--dtype", default="auto", help="--detail-time's dtype (auto: what generate picks)")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--detail-child", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--quality", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--seed", type=int, default=0, help=argparse.SUPPRESS)
    p.add_argument("--prompt", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        return child(args)
    if args.detail_child:
        return detail_child(args)
    return detail_time(args) if args.detail_time else speed(args) if args.speed else quality(args)


if __name__ == "__main__":
    main()
