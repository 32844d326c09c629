"""What a user waits for: each command in a cold process, end to end, against its target.

    python benchmarks/latency.py [--runs 5] [--only help requests generate-one generate-scene warm]

Each run is a new `matfuse-usd` process (cold interpreter; the disk and the ONNX graph cache warm:
one untimed run of each generate case fills them first). Prints the median wall time of the runs,
the fastest and slowest, and each target met or missed. Targets (issue 42, 2 cores, quiet machine):
`--help` <= 0.3 s, `requests SCENE` <= 1.0 s, `generate` of one 256^2 request with the shipped model
<= 5 s, of the example scene (six requests) <= 8 s. Also prints, once, the imports each command
pays for (`-X importtime`: the largest top-level packages).

`warm` is what an artist waits for in a DCC: one process with the shipped model loaded (the hooks
API), one 256^2 request end to end (requests read, maps generated, textures and the layer
written; no thumbnail) --runs times after a first untimed one, each into a fresh layer; target
<= 1.0 s.
"""

import argparse
import json
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "examples" / "scene.usda"
OURS = {"matfuse_usd", "site", "runpy"}  # our own package's time is its libraries' (listed) and its own
TARGETS = {"help": 0.3, "requests": 1.0, "generate-one": 5.0, "generate-scene": 8.0, "warm": 1.0}

WARM = """
import json, statistics, sys, time
from pxr import Sdf
from matfuse_usd import JobOptions
from matfuse_usd.hooks import process
from matfuse_usd.usd.scene import open_scene

scene, folder, runs = sys.argv[1], sys.argv[2], int(sys.argv[3])
options, pool, times = JobOptions(thumbnail=False), {}, []
for run in range(runs + 1):
    start = time.perf_counter()
    stage = open_scene(scene)
    layer = Sdf.Layer.CreateNew(f"{folder}/looks{run}.usda")
    result = process(stage, layer, options, pool)
    layer.Save()
    assert result.materials and not result.errors, result.errors
    times.append(time.perf_counter() - start)
print(json.dumps(times[1:]))
"""

ONE_REQUEST = """#usda 1.0
(
    defaultPrim = "World"
    metersPerUnit = 1
    upAxis = "Y"
)

def Xform "World"
{
    def Mesh "Floor" (
        prepend apiSchemas = ["MatFuseRequestAPI"]
    )
    {
        int[] faceVertexCounts = [4]
        int[] faceVertexIndices = [0, 1, 2, 3]
        point3f[] points = [(-1, 0, -1), (1, 0, -1), (1, 0, 1), (-1, 0, 1)]
        texCoord2f[] primvars:st = [(0, 0), (1, 0), (1, 1), (0, 1)] (interpolation = "vertex")
        string matfuse:prompt = "worn red bricks"
        int matfuse:seed = 3
    }
}
"""


def commands(work: Path) -> dict[str, list[str]]:
    one = work / "one.usda"
    one.write_text(ONE_REQUEST)
    return {"help": ["--help"],
            "requests": ["requests", str(EXAMPLE)],
            "generate-one": ["generate", str(one), "--out", str(work / "one"), "--quiet"],
            "generate-scene": ["generate", str(EXAMPLE), "--out", str(work / "scene"), "--quiet"]}


def run(args: list[str], importtime: bool = False) -> tuple[float, str]:
    cli = [sys.executable, *(["-X", "importtime"] if importtime else []), "-m", "matfuse_usd.cli", *args]
    start = time.perf_counter()
    out = subprocess.run(cli, capture_output=True, text=True, cwd=REPO)
    seconds = time.perf_counter() - start
    if out.returncode not in (0, 1):
        raise SystemExit(f"{' '.join(args)}: exit {out.returncode}: {out.stderr.strip()[-500:]}")
    return seconds, out.stderr


def heaviest_imports(stderr: str, count: int = 6) -> str:
    """Import time per package, from `-X importtime`: the cumulative time of every import that
    enters a package from outside it (children print before their parent, so read it backwards)."""
    per_package, stack = Counter(), []
    for line in reversed(stderr.splitlines()):
        m = re.match(r"import time:\s+\d+ \|\s+(\d+) \|( *)(\S+)", line)
        if not m:
            continue
        depth, package = len(m.group(2)) - 1, m.group(3).split(".")[0]
        del stack[depth:]
        if (not stack or stack[-1] != package) and package not in OURS:
            per_package[package] += int(m.group(1))
        stack.append(package)
    return ", ".join(f"{name} {us / 1e6:.2f} s" for name, us in per_package.most_common(count))


def warm_request(work: Path, runs: int) -> None:
    out = subprocess.run([sys.executable, "-c", WARM, str(work / "one.usda"), str(work), str(runs)],
                         capture_output=True, text=True, cwd=REPO)
    if out.returncode:
        raise SystemExit(f"warm: exit {out.returncode}: {out.stderr.strip()[-500:]}")
    times = json.loads(out.stdout.splitlines()[-1])
    median = statistics.median(times)
    verdict = "met" if median <= TARGETS["warm"] else "MISSED"
    print(f"{'warm':15s} median {median:6.2f} s (min {min(times):.2f}, max {max(times):.2f}, {runs} requests in one "
          f"process after a first); target <= {TARGETS['warm']:g} s: {verdict}")


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--only", nargs="+", choices=tuple(TARGETS), default=list(TARGETS))
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        cases = commands(work)
        for name in args.only:
            if name == "warm":
                warm_request(work, args.runs)
                continue
            _, stderr = run(cases[name], importtime=True)  # warms the disk and the ONNX cache too
            times = []
            for _ in range(args.runs):
                shutil.rmtree(work / "one", ignore_errors=True)
                shutil.rmtree(work / "scene", ignore_errors=True)
                times.append(run(cases[name])[0])
            median = statistics.median(times)
            verdict = "met" if median <= TARGETS[name] else "MISSED"
            print(f"{name:15s} median {median:6.2f} s (min {min(times):.2f}, max {max(times):.2f}, {args.runs} runs); "
                  f"target <= {TARGETS[name]:g} s: {verdict}")
            print(f"{'':15s} imports: {heaviest_imports(stderr)}")


if __name__ == "__main__":
    main()
