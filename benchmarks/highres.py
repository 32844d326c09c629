"""Production resolution: memory, cost per pixel, consistency, detail and seams of two-pass generation.

    python benchmarks/highres.py [--sizes 1024 2048 4096] [--runs 3] [--runs-large 1] [--families leather bricks]
                                 [--strength 0.3] [--vq-tile 1024] [--model default]

Shipped model, 2 threads, tileable requests of extent 1 (the 256^2 material at more texels) from a
procedural family's prompt. Every run is its own process (a fresh seed each, so its peak RSS is its
own and the quality figures average over seeds); one 512^2 warm-up exports the window-sized ONNX
graph first. Prints per size the median seconds and peak RSS, then the quality figures, each against
issue 18's targets, met or missed:
- peak RSS <= 4 GB at 2048^2 and <= 6 GB at 4096^2; seconds per pixel at 2048^2 and 4096^2 <= 1.5x
  that of 1024^2;
- consistency: the diffuse box-downsampled to 256^2 within RMSE 0.06 of the 256^2 material;
- detail: mean gradient magnitude of the diffuse and normal >= 1.5x that of the 256^2 material
  upsampled bicubically, and within +-30 % of the family's procedural maps rendered at the same size
  (held-out seeds); in brackets the same ratio to the truth of the 256^2 material itself, which says
  how much of a miss the model has at its native size already;
- seams: seam ratio <= 1.2 across the wrap edges and <= 1.1 along every window boundary. A window
  boundary's ratio is the mean |difference| across the pixel line where a window starts or ends over
  that across the latent-pixel lines 1 and 2 latent pixels either side (inside the windows, and on
  the VQ's latent grid like the edge itself). The windows roll, so every sampling step's grid is
  measured: the figure is the mean over the edge lines of every step (the worst map), beside the
  worst single line; in brackets the same over the control lines, each edge line half a stride on
  (what a seamless map gives: the worst of hundreds of lines is above 1 on it too). Lines near the
  wrap edge are left to the wrap seam's figure.
  The wrap seam of the 256^2 preview and of the procedural maps are printed beside it: families laid
  out on a grid (bricks, planks, tiles) have a mortar line or gap on the wrap edge by design, which
  the ratio cannot tell from a seam.
The figures of the time and memory table come from the first family.
`--encode-maps` starts the detail pass from the structure's maps resized and encoded again at every
size, `--from-latent` from its latent upsampled at every size (the pipeline: the latent up to 2x);
`--raw` reports the detail pass without `keep_structure` (how far the pass alone drifts);
`--native-density` tells a density-conditioned model density 1 in the detail pass (what the
condition itself adds, with the same weights).
"""

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time

TARGET_RSS_GB = {2048: 4.0, 4096: 6.0}
TARGET_PER_PIXEL = 1.5  # x the seconds per pixel at 1024^2
TARGET_RMSE, TARGET_DETAIL, TARGET_GT_BAND, TARGET_WRAP, TARGET_WINDOW = 0.06, 1.5, 0.30, 1.2, 1.1
HELD_OUT_SEED = 1_000_000


def gradient(image) -> float:
    """Mean gradient magnitude (central differences, per channel, averaged)."""
    import numpy as np
    img = np.asarray(image, dtype=np.float32)
    gy, gx = np.gradient(img, axis=(0, 1))
    return float(np.sqrt(gx * gx + gy * gy).mean())


def line_differences(image):
    """Mean |difference| across each pixel line: (rows, cols); [i] is between lines i-1 and i."""
    import numpy as np
    img = np.asarray(image, dtype=np.float32)
    img = img if img.ndim == 3 else img[..., None]
    return (np.abs(img - np.roll(img, 1, axis=0)).mean(axis=(1, 2)),
            np.abs(img - np.roll(img, 1, axis=1)).mean(axis=(0, 2)))


def local_ratios(image, lines, step: int):
    """Per pixel line of `lines` (indices along both axes): the mean |difference| across it over that
    across the lines 1 and 2 latent pixels (`step` map pixels) either side: lines on the same grid of
    the VQ's latent pixels, inside the windows. About 1 where a window edge leaves no seam."""
    import numpy as np
    ratios = []
    for diffs in line_differences(image):
        n = len(diffs)
        for i in lines:
            around = [diffs[(i + k * step) % n] for k in (-2, -1, 1, 2)]
            ratios.append(float(diffs[i]) / max(float(np.mean(around)), 1e-12))
    return ratios


def window_seams(maps, grids: list[list[int]], window: int, step: int):
    """((mean ratio, worst line's ratio) over the pixel lines where a window starts or ends, pooled
    over every sampling step's grid (`grids`: each step's window starts, in latent pixels), for the
    worst map; the same over the control lines: each of those half a stride on)."""
    import numpy as np
    size = maps.diffuse.shape[0]
    seams, controls = [], []
    for starts in grids:
        edges = sorted({s * step % size for s in starts} | {(s + window) * step % size for s in starts})

        def distance(line, to):
            return min(min(abs(line - e), size - abs(line - e)) for e in to)
        # As many lines, half a stride on (as far from the edges as the grid allows); neither set
        # within 3 latent pixels of the wrap edge, which has its own figure.
        middle = [(e + (window - window // 4) // 2 * step) % size for e in edges]
        middle = [line for line in middle if distance(line, [0]) >= 3 * step]
        edges = [line for line in edges if distance(line, [0]) >= 3 * step]
        for lines, out in ((edges, seams), (middle, controls)):
            out.append([local_ratios(image, lines, step) for _, image in maps.items()])

    def summary(per_grid):  # per_grid[step][map]: ratios of that step's lines in that map
        per_map = list(zip(*per_grid))
        return (max(float(np.mean(np.concatenate(steps))) for steps in per_map),
                max(max(max(r) for r in steps) for steps in per_map))
    return summary(seams), summary(controls)


def child(args) -> None:
    import numpy as np
    import torch

    from matfuse_lab.evaluate import family_prompt
    from matfuse_usd.model import highres
    from matfuse_usd.model.pipeline import MatFusePipeline
    from matfuse_usd.model.tiling import seam_ratio
    from matfuse_usd.model.windows import WindowedUNet
    from matfuse_usd.request import MaterialRequest
    torch.set_num_threads(2)
    grids = []  # each UNet call's window starts (latent pixels), rows then columns
    window_rows = WindowedUNet._window_rows

    def recording(self, n, shift=0.5):
        rows = window_rows(self, n, shift)
        grids.append([int(r[0]) for r in rows])
        return rows
    WindowedUNet._window_rows = recording
    if args.raw:
        highres.keep_structure = lambda detailed, coarse, wrap: detailed.clamp_(-1, 1)
    if args.native_density:
        highres.detail_density = lambda size, structure: 1.0
    pipe = MatFusePipeline.from_pretrained(args.model, device="cpu", detail_strength=args.strength,
                                           vq_tile=args.vq_tile)
    if args.encode_maps or args.from_latent:  # else the pipeline's own choice by scale
        pipe.latent_detail_scale = 0 if args.encode_maps else float("inf")
    request = MaterialRequest(prompt=family_prompt(args.family), seed=args.seed, resolution=args.size)
    start = time.perf_counter()
    final = pipe(request, progress=False)
    seconds = time.perf_counter() - start
    rss_gb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    out = {"size": args.size, "seed": args.seed, "seconds": seconds, "rss_gb": rss_gb}
    if not args.quality:
        print(json.dumps(out))
        return

    import cv2

    from matfuse_lab.data.procedural import procedural_maps
    size, native = args.size, pipe.model.config.resolution
    preview = pipe(MaterialRequest(prompt=request.prompt, seed=args.seed, resolution=native), progress=False)
    f = size // native
    down = final.diffuse.reshape(native, f, native, f, 3).mean((1, 3))
    out["rmse"] = float(np.sqrt(((down - preview.diffuse) ** 2).mean()))
    truth = procedural_maps(HELD_OUT_SEED + args.seed, size, family=args.family)[0]
    truth_native = procedural_maps(HELD_OUT_SEED + args.seed, native, family=args.family)[0]
    step = pipe.model.config.vq.downsample
    grids = [g for i, g in enumerate(grids[::2]) if g not in grids[::2][:i]]  # one per distinct call
    for name in ("diffuse", "normal"):
        image = getattr(final, name)
        bicubic = cv2.resize(getattr(preview, name), (size, size), interpolation=cv2.INTER_CUBIC)
        out[f"{name}_gradient"] = gradient(image)
        out[f"{name}_gradient_bicubic"] = gradient(bicubic)
        out[f"{name}_gradient_truth"] = gradient(getattr(truth, name))
        out[f"{name}_gradient_preview"] = gradient(getattr(preview, name))
        out[f"{name}_gradient_truth_native"] = gradient(getattr(truth_native, name))
    out["wrap_seam"] = max(seam_ratio(image) for _, image in final.items())
    out["wrap_seam_preview"] = max(seam_ratio(image) for _, image in preview.items())
    out["wrap_seam_truth"] = max(seam_ratio(image) for _, image in truth.items())
    seams, control = window_seams(final, grids, native // step, step)
    out["window_seam"], out["window_seam_line"] = seams
    out["window_seam_control"], out["window_seam_line_control"] = control
    out["window_grids"] = len(grids)
    print(json.dumps(out))


def run_child(args, size: int, seed: int, quality: bool) -> dict:
    command = [sys.executable, __file__, "--child", "--size", str(size), "--seed", str(seed), "--model", args.model,
               "--family", args.family, "--strength", str(args.strength), "--vq-tile", str(args.vq_tile),
               *(["--native-density"] if args.native_density else []), *(["--encode-maps"] if args.encode_maps else []),
               *(["--from-latent"] if args.from_latent else [])]
    command += ["--quality"] if quality else []
    command += ["--raw"] if args.raw else []
    done = subprocess.run(command, capture_output=True, text=True)
    if done.returncode:
        raise SystemExit(f"{size}^2 seed {seed} failed:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def verdict(ok: bool) -> str:
    return "met" if ok else "MISSED"


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--sizes", type=int, nargs="+", default=[1024, 2048, 4096])
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--runs-large", type=int, help="runs at 4096^2 and above (default --runs)")
    p.add_argument("--families", nargs="+", default=["leather", "bricks"])
    p.add_argument("--family", help=argparse.SUPPRESS)
    p.add_argument("--strength", type=float, default=0.3)
    p.add_argument("--vq-tile", type=int, default=1024)
    p.add_argument("--model", default="default")
    p.add_argument("--raw", action="store_true", help="without keep_structure")
    p.add_argument("--encode-maps", action="store_true",
                   help="the detail pass from the structure's maps resized and encoded, at every size")
    p.add_argument("--from-latent", action="store_true",
                   help="the detail pass from the structure's latent upsampled, at every size")
    p.add_argument("--native-density", action="store_true",
                   help="a density-conditioned model told density 1 in the detail pass (what the condition adds)")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--size", type=int, help=argparse.SUPPRESS)
    p.add_argument("--seed", type=int, default=0, help=argparse.SUPPRESS)
    p.add_argument("--quality", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        return child(args)

    args.family = args.families[0]
    run_child(args, 512, 0, quality=False)  # warm-up: the window graph's ONNX export
    by_family = {}
    for family in args.families:
        args.family = family
        by_family[family] = results = {}
        for size in args.sizes:
            runs = args.runs_large if size >= 4096 and args.runs_large else args.runs
            results[size] = []
            for seed in range(runs):
                results[size].append(run_child(args, size, seed, quality=True))
                print(json.dumps({"family": family, **results[size][-1]}), flush=True)
    print(f"\n{args.model}: strength {args.strength}, VQ tile {args.vq_tile}{', raw' if args.raw else ''}"
          f"{', detail pass told density 1' if args.native_density else ''}")
    speed_table(by_family[args.families[0]], args.families[0])
    for family, results in by_family.items():
        quality_table(results, family)


def speed_table(results: dict, family: str) -> None:
    print(f"\n{family}: size   runs  seconds (median)  s per Mpx  peak RSS GB (median)")
    per_pixel = {}
    for size, rs in results.items():
        seconds = statistics.median(r["seconds"] for r in rs)
        rss = statistics.median(r["rss_gb"] for r in rs)
        per_pixel[size] = seconds / size ** 2
        target = f"  (target <= {TARGET_RSS_GB[size]:g}: {verdict(rss <= TARGET_RSS_GB[size])})" \
            if size in TARGET_RSS_GB else ""
        print(f"{'':<{len(family) + 2}}{size:<6} {len(rs):<5} {seconds:<17.1f} {per_pixel[size] * 1e6:<10.2f} {rss:.2f}{target}")
    if 1024 in per_pixel:
        for size in (2048, 4096):
            if size in per_pixel:
                ratio = per_pixel[size] / per_pixel[1024]
                print(f"seconds per pixel {size}^2 / 1024^2: {ratio:.2f} (target <= {TARGET_PER_PIXEL}: "
                      f"{verdict(ratio <= TARGET_PER_PIXEL)})")



def quality_table(results: dict, family: str) -> None:
    print(f"\n{family}\nsize   RMSE to 256^2   diffuse grad: /bicubic /truth (256^2)   "
          "normal grad: /bicubic /truth (256^2)   wrap seam (preview, truth)  window seam (control)  "
          "worst window line (control)")
    for size, rs in results.items():
        def mean(key):
            return statistics.mean(r[key] for r in rs)
        ratios, native = {}, {}
        for name in ("diffuse", "normal"):
            ratios[name] = (mean(f"{name}_gradient") / mean(f"{name}_gradient_bicubic"),
                            mean(f"{name}_gradient") / mean(f"{name}_gradient_truth"))
            native[name] = mean(f"{name}_gradient_preview") / mean(f"{name}_gradient_truth_native")
        rmse, wrap, window = mean("rmse"), max(r["wrap_seam"] for r in rs), max(r["window_seam"] for r in rs)
        control = max(r["window_seam_control"] for r in rs)
        line, line_control = (max(r[k] for r in rs) for k in ("window_seam_line", "window_seam_line_control"))
        wrap_refs = f"({max(r['wrap_seam_preview'] for r in rs):.2f}, {max(r['wrap_seam_truth'] for r in rs):.2f})"
        print(f"{size:<6} {rmse:<15.4f} {ratios['diffuse'][0]:>15.2f} {ratios['diffuse'][1]:>6.2f} "
              f"({native['diffuse']:.2f}) {ratios['normal'][0]:>14.2f} {ratios['normal'][1]:>6.2f} "
              f"({native['normal']:.2f})   {wrap:<5.2f} {wrap_refs:<21} {window:.2f} ({control:.2f})  "
              f"{line:.2f} ({line_control:.2f})")
        checks = [("consistency", rmse <= TARGET_RMSE)]
        for name, (bicubic, truth) in ratios.items():
            checks += [(f"{name} detail vs bicubic", bicubic >= TARGET_DETAIL),
                       (f"{name} detail vs truth", abs(truth - 1) <= TARGET_GT_BAND)]
        checks += [("wrap seam", wrap <= TARGET_WRAP), ("window seams", window <= TARGET_WINDOW)]
        print("       " + ", ".join(f"{name} {verdict(ok)}" for name, ok in checks))


if __name__ == "__main__":
    main()
