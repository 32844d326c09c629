"""Memory and time of one scene with many requests: the maps are written as they are made.

    python benchmarks/many_requests.py [--counts 100 500 2000] [--resolution 64] [--model default]

Builds a scene of COUNT quads, each a request (1 step, RESOLUTION px, its own seed), and runs
`matfuse-usd generate --no-thumbnail` on it in a child process per count: prints the wall time, the
time per request and the child's peak RSS. Targets (issue 42, 2 cores): 2,000 requests at 64 px
within 1.5 GB peak RSS, 1,000 at 256 px within 2 GB, and time linear in the count (the time per
request at the largest count within 1.5x that at the smallest).
"""

import argparse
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


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--counts", type=int, nargs="+", default=[100, 500, 2000])
    parser.add_argument("--resolution", type=int, default=64)
    parser.add_argument("--model", default="default")
    args = parser.parse_args()
    per_request = {}
    with tempfile.TemporaryDirectory() as tmp:
        for count in args.counts:
            source = scene(count, args.resolution, Path(tmp) / f"scene{count}.usda")
            argv = ["matfuse-usd", "generate", str(source), "--out", str(Path(tmp) / f"out{count}"), "--model",
                    args.model, "--no-thumbnail", "--quiet"]
            start = time.perf_counter()
            run = subprocess.run([sys.executable, "-c", CHILD, *argv], capture_output=True, text=True, cwd=REPO)
            seconds = time.perf_counter() - start
            if run.returncode:
                raise SystemExit(f"{count} requests: exit {run.returncode}: {run.stderr.strip()[-500:]}")
            peak_gb = int(run.stderr.strip().splitlines()[-1].split()[-1]) / 2**20  # the child's own peak
            per_request[count] = seconds / count
            target = TARGET_GB.get(args.resolution)
            verdict = f"; target <= {target:g} GB: {'met' if peak_gb <= target else 'MISSED'}" if target else ""
            print(f"{count:5d} requests at {args.resolution} px: {seconds:7.1f} s ({per_request[count]:.3f} s a "
                  f"request), peak RSS {peak_gb:.2f} GB{verdict}", flush=True)
    first, last = per_request[min(per_request)], per_request[max(per_request)]
    print(f"time per request at {max(per_request)} / at {min(per_request)}: {last / first:.2f}x; "
          f"target <= 1.5x (linear): {'met' if last / first <= 1.5 else 'MISSED'}")


if __name__ == "__main__":
    main()
