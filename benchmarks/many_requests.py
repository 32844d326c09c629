"""Memory and time of one scene with many requests: the maps are written as they are made.

    python benchmarks/many_requests.py [--counts 100 500 2000] [--resolution 64] [--model default]
                                       [--commands generate batch] [--rounds 1]

Builds a scene of COUNT quads, each a request (1 step, RESOLUTION px, its own seed), and runs
`matfuse-usd generate --no-thumbnail` (and with `--commands generate batch`, `matfuse-usd batch
--no-thumbnail` into a fresh output root, its cache empty) on it in a child process per count and
round, the commands alternating: prints each run's wall time, time per request and the child's peak
RSS, then the median time per request of each command. Targets (2 cores): 2,000 requests at 64 px
within 1.5 GB peak RSS, 1,000 at 256 px within 2 GB, time linear in the count (the time per request
at the largest count within 1.5x that at the smallest), and batch at least as fast per request as
generate.
"""

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TARGET_GB = {64: 1.5, 256: 2.0}
# The command line in this child, which prints its own peak RSS (KiB) as its last stderr line.
CHILD = ("import resource, runpy, sys\nsys.argv = sys.argv[1:]\ntry:\n    runpy.run_module('matfuse_usd.cli', "
         "run_name='__main__')\nfinally:\n    print('peak', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, "
         "file=sys.stderr)\n")


def scene(count: int, resolution: int, path: Path) -> Path:
    quads = []
    for i in range(count):
        x = i % 64
        z = i // 64
        quads.append(f'''    def Mesh "Q{i}" (
        prepend apiSchemas = ["MatFuseRequestAPI"]
    )
    {{
        int[] faceVertexCounts = [4]
        int[] faceVertexIndices = [0, 1, 2, 3]
        point3f[] points = [({x}, 0, {z}), ({x + 1}, 0, {z}), ({x + 1}, 0, {z + 1}), ({x}, 0, {z + 1})]
        texCoord2f[] primvars:st = [(0, 0), (1, 0), (1, 1), (0, 1)] (interpolation = "vertex")
        string matfuse:prompt = "worn red bricks"
        int matfuse:seed = {i}
        int matfuse:steps = 1
        int matfuse:resolution = {resolution}
    }}
''')
    path.write_text('#usda 1.0\n(\n    defaultPrim = "World"\n)\n\ndef Xform "World"\n{\n' + "".join(quads) + "}\n")
    return path


def run(command: str, source: Path, out: Path, model: str) -> tuple[float, float]:
    """(seconds, peak RSS GB) of one command on `source` in a child process."""
    argv = ["matfuse-usd", command, str(source), "--out", str(out), "--model", model, "--no-thumbnail"]
    argv += ["--quiet"] if command == "generate" else []
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", CHILD, *argv], capture_output=True, text=True, cwd=REPO)
    seconds = time.perf_counter() - start
    if done.returncode:
        raise SystemExit(f"{command} {source.name}: exit {done.returncode}: {done.stderr.strip()[-500:]}")
    return seconds, int(done.stderr.strip().splitlines()[-1].split()[-1]) / 2**20  # the child's own peak


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--counts", type=int, nargs="+", default=[100, 500, 2000])
    parser.add_argument("--resolution", type=int, default=64)
    parser.add_argument("--model", default="default")
    parser.add_argument("--commands", nargs="+", choices=("generate", "batch"), default=["generate"])
    parser.add_argument("--rounds", type=int, default=1)
    args = parser.parse_args()
    per_request = {(c, n): [] for c in args.commands for n in args.counts}
    with tempfile.TemporaryDirectory() as tmp:
        for count in args.counts:
            source = scene(count, args.resolution, Path(tmp) / f"scene{count}.usda")
            for round_ in range(args.rounds):
                for command in args.commands:
                    seconds, peak_gb = run(command, source, Path(tmp) / f"{command}{count}_{round_}", args.model)
                    per_request[command, count].append(seconds / count)
                    target = TARGET_GB.get(args.resolution)
                    verdict = f"; target <= {target:g} GB: {'met' if peak_gb <= target else 'MISSED'}" if target else ""
                    print(f"{command:8s} {count:5d} requests at {args.resolution} px: {seconds:7.1f} s "
                          f"({seconds / count:.3f} s a request), peak RSS {peak_gb:.2f} GB{verdict}", flush=True)
    median = {key: statistics.median(v) for key, v in per_request.items()}
    for command in args.commands:
        first, last = median[command, min(args.counts)], median[command, max(args.counts)]
        print(f"{command}: median s a request " + ", ".join(f"{median[command, n]:.3f} at {n}" for n in args.counts)
              + f"; at {max(args.counts)} / at {min(args.counts)}: {last / first:.2f}x; target <= 1.5x (linear): "
              f"{'met' if last / first <= 1.5 else 'MISSED'}")
    if {"generate", "batch"} <= set(args.commands):
        for n in args.counts:
            ratio = median["batch", n] / median["generate", n]
            print(f"{n} requests: batch / generate per request {ratio:.2f}x; target <= 1 (beyond noise): "
                  f"{'met' if ratio <= 1.05 else 'MISSED'} (within 5 %: run-to-run noise)")


if __name__ == "__main__":
    main()
