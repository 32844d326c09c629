"""Time and peak memory of the VQ decode, whole against tiled, as the maps grow.

    python benchmarks/tiled_decode.py [--model default|official|FOLDER] [--sizes 512 1024 2048] [--tile 512]
                                      [--runs 3] [--sample 1]

Each (size, mode) runs in its own process, so its peak RSS is its own. Prints the median time of
`--runs` decodes of one random latent, the process's peak RSS, that peak above the loaded model's
RSS (the decode's working memory, the output maps included), and how far the tiled maps are from
the whole decode. Target (issue 17): the tiled decode's working memory stops growing with the
channels x pixels of the full-size activations; within 1e-3 of the whole decode.
"""

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time


def child(model: str, size: int, tile: int | None, runs: int, sample: int) -> dict:
    import torch

    from matfuse_usd.model.pipeline import MatFusePipeline

    torch.manual_seed(0)
    pipe = MatFusePipeline.from_pretrained(model, device="cpu")
    model_ = pipe.model
    f = model_.config.vq.downsample
    latent = torch.randn(1, model_.config.vq.latent_channels, size // f, size // f)
    with torch.no_grad():
        model_.from_latent(latent[..., :8, :8])  # warm-up
        loaded = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
        times = []
        for _ in range(runs):
            start = time.perf_counter()
            maps = model_.from_latent(latent, tile=tile, norm_sample=sample)
            times.append(time.perf_counter() - start)
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
        error = relative = None
        if tile:  # against the whole decode, measured after the peak was read
            whole = model_.from_latent(latent)
            error = (maps - whole).abs().max().item()
            relative = ((maps - whole).std() / whole.std()).item()
    return {"seconds": statistics.median(times), "peak_gb": peak, "working_gb": peak - loaded, "error": error,
            "relative": relative}


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--model", default="default")
    parser.add_argument("--sizes", type=int, nargs="+", default=[512, 1024, 2048])
    parser.add_argument("--tile", type=int, default=512)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--sample", type=int, default=1, help="GroupNorm statistics from one tile in N")
    parser.add_argument("--child", nargs=3, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        size, tile = int(args.child[0]), int(args.child[1]) or None
        print(json.dumps(child(args.model, size, tile, args.runs, args.sample)))
        return
    print(f"model {args.model}, tile {args.tile} px, statistics from 1 tile in {args.sample}, "
          f"median of {args.runs} decodes, 1 material")
    for size in args.sizes:
        for tile in (0, args.tile) if size > args.tile else (0,):  # maps no larger than a tile decode whole
            out = subprocess.run([sys.executable, __file__, "--model", args.model, "--runs", str(args.runs),
                                  "--sample", str(args.sample), "--child", str(size), str(tile), "-"],
                                 capture_output=True, text=True, check=True)
            r = json.loads(out.stdout.strip().splitlines()[-1])
            mode = f"tiled {tile}" if tile else "whole"
            error = ""
            if r["error"] is not None and args.sample > 1:
                error = f", tiled - whole: {100 * r['relative']:.1f} % of the maps' spread (max {r['error']:.1e})"
            elif r["error"] is not None:
                error = (f", max |tiled - whole| {r['error']:.1e} (<= 1e-3: "
                         f"{'met' if r['error'] <= 1e-3 else 'missed'})")
            print(f"{size:>5}^2 {mode:>9}: {r['seconds']:.2f} s, peak RSS {r['peak_gb']:.2f} GB "
                  f"(decode {r['working_gb']:.2f} GB){error}")


if __name__ == "__main__":
    main()
