"""`batch` at library scale: many tiny scenes, shard processes sharing one output root, kills.

    python benchmarks/library_scale.py [--scenes 10000] [--shards 4] [--kills 2] [--threads N] [--work DIR]

Builds SCENES one-request scenes (a tiny random model, 1 step, 64^2) in nested folders, then:
  1. discovery of the whole library, timed in this process;
  2. a clean single-process run (the reference);
  3. SHARDS concurrent shard processes on one fresh --out, KILLS of them killed -9 at random
     moments and restarted: every scene must end done, outputs byte-identical to the reference;
     each shard (and the reference) runs with `--threads` (default: its share of the cores, at least
     1), as a farm's tasks sharing a node should;
  4. a second pass of one process over the done library: the per-scene cost of a SKIP.
Per-scene costs come from each report's own per-scene seconds (medians); the overhead of an OK is
its seconds less the model's own time for the same request, measured here (median of 20). Peak
RSS is the largest of the child processes'. Lock holds are timed in the shard processes by a
`sitecustomize` this script puts on their path (filelock's acquire and release, from the first
acquire to the last release); the package itself is not instrumented. Every target prints met or
missed.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import random
import resource
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

TARGETS = {"skip_ms": 20, "ok_overhead_ms": 200, "discovery_s": 10, "rss_gb": 1.0, "lock_s": 1.0}
LOCK_TIMER = '''import os, time, filelock
_acquire, _release, _since = filelock.BaseFileLock.acquire, filelock.BaseFileLock.release, {}
def acquire(self, *a, **k):
    proxy = _acquire(self, *a, **k)
    _since.setdefault(id(self), time.perf_counter())
    return proxy
def release(self, force=False):
    _release(self, force)
    if not self.is_locked and id(self) in _since:
        with open(os.path.join(os.environ["MATFUSE_LOCK_TIMES"], f"{os.getpid()}.txt"), "a") as f:
            f.write(f"{time.perf_counter() - _since.pop(id(self)):.6f} {self.lock_file}\\n")
filelock.BaseFileLock.acquire, filelock.BaseFileLock.release = acquire, release
'''
SCENE = '''#usda 1.0
(
    defaultPrim = "World"
)
def Xform "World"
{{
    def Mesh "Tile" (
        prepend apiSchemas = ["MatFuseRequestAPI"]
    )
    {{
        int[] faceVertexCounts = [4]
        int[] faceVertexIndices = [0, 1, 2, 3]
        point3f[] points = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)]
        string matfuse:prompt = "slate tiles {i}"
        int matfuse:seed = {i}
        int matfuse:resolution = 64
        int matfuse:steps = 1
    }}
}}
'''


def build(work: Path, count: int) -> tuple[Path, Path]:
    import torch

    from matfuse_usd.model.checkpoint import save_pretrained
    from matfuse_usd.model.config import tiny
    from matfuse_usd.model.matfuse import MatFuseModel
    lib = work / "lib"
    for i in range(count):
        path = lib / f"a{i // 1000:02d}" / f"b{i // 100 % 10}" / f"scene_{i:05d}.usda"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(SCENE.format(i=i))
    torch.manual_seed(0)
    return lib, save_pretrained(MatFuseModel(tiny()), work / "tiny")


def batch(lib, out, model, *extra, locks: Path | None = None) -> subprocess.Popen:
    """A batch process; with `locks` (a folder holding sitecustomize.py), its lock holds are timed there."""
    env = dict(os.environ)
    if locks:
        env.update(PYTHONPATH=os.pathsep.join([str(locks), env.get("PYTHONPATH", "")]), MATFUSE_LOCK_TIMES=str(locks))
    return subprocess.Popen([sys.executable, "-m", "matfuse_usd.cli", "batch", str(lib), "--out", str(out),
                             "--model", str(model), "--no-thumbnail", "--backend", "eager", *map(str, extra)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=REPO, env=env)


def lock_holds(folder: Path) -> list[tuple[float, str]]:
    return sorted(((float(held), name) for f in folder.glob("*.txt") for held, name in
                   (line.split(" ", 1) for line in f.read_text().splitlines())), reverse=True)


def digests(out: Path) -> dict[str, str]:
    return {p.relative_to(out).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(out.rglob("*")) if p.is_file() and ".cache" not in p.parts and ".reports" not in p.parts
            and p.name != ".matfuse.lock"}


def seconds(report: Path, status: str) -> list[float]:
    return [r["seconds"] for r in json.loads(report.read_text()) if r["status"] == status]


def model_seconds(model: Path) -> float:
    """The model's own time for one of the library's requests, median of 20."""
    from matfuse_usd.model.pipeline import MatFusePipeline
    from matfuse_usd.request import MaterialRequest
    pipe = MatFusePipeline.from_pretrained(str(model), device="cpu", backend="eager")
    times = []
    for i in range(21):
        start = time.perf_counter()
        pipe(MaterialRequest(prompt=f"slate tiles {i}", seed=i, resolution=64, steps=1), progress=False)
        times.append(time.perf_counter() - start)
    return statistics.median(times[1:])


def verdict(ok: bool) -> str:
    return "met" if ok else "MISSED"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=10000)
    parser.add_argument("--shards", type=int, default=4)
    parser.add_argument("--kills", type=int, default=2)
    parser.add_argument("--threads", type=int, help="of each shard process (default: cores / shards, at least 1)")
    parser.add_argument("--work", help="folder to build in (default: a temporary one, removed)")
    parser.add_argument("--seed", type=int, default=0, help="of the kill moments")
    args = parser.parse_args()
    rng = random.Random(args.seed)
    threads = args.threads or max(1, (os.cpu_count() or 1) // args.shards)
    work = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="matfuse-scale-"))
    try:
        lib, model = build(work, args.scenes)
        from matfuse_usd.batch import discover
        start = time.perf_counter()
        found = discover([str(lib)], str(work / "ref"))
        discovery = time.perf_counter() - start
        assert len(found) == args.scenes, len(found)

        start = time.perf_counter()
        # the same thread count as the shards: float sums, so the maps' last bits, depend on it
        batch(lib, work / "ref", model, "--threads", threads, "--report", work / "ref.json").wait()
        reference_wall = time.perf_counter() - start

        out = work / "out"
        locks = work / "locks"
        locks.mkdir()
        (locks / "sitecustomize.py").write_text(LOCK_TIMER)
        shard = ["--threads", threads, "--shard"]
        procs = {i: batch(lib, out, model, *shard, f"{i}/{args.shards}", "--report", work / f"shard{i}.json",
                          locks=locks) for i in range(args.shards)}
        for victim in rng.sample(range(args.shards), min(args.kills, args.shards)):
            time.sleep(rng.uniform(0.2, 0.8) * reference_wall / args.shards)
            procs[victim].send_signal(signal.SIGKILL)
            procs[victim].wait()
            procs[victim] = batch(lib, out, model, *shard, f"{victim}/{args.shards}", "--report",
                                  work / f"shard{victim}.json", locks=locks)
        for p in procs.values():
            p.wait()
        identical = digests(out) == digests(work / "ref")
        reported = [r for i in range(args.shards) for r in json.loads((work / f"shard{i}.json").read_text())]
        every_scene_once = sorted(r["scene"] for r in reported) == sorted(s.relative for s in found)
        no_temporaries = not list(out.rglob("*.tmp"))

        # A SKIP is too quick for the report's per-scene seconds: a pass over the done library, less a
        # pass over one done scene (the process's start-up), per scene; median of 3.
        one = work / "one"
        (one / "x").mkdir(parents=True)
        shutil.copy(found[0].path, one / "x" / found[0].path.name)
        batch(one, work / "one_out", model).wait()
        passes = []
        for _ in range(3):
            start = time.perf_counter()
            batch(one, work / "one_out", model).wait()
            single = time.perf_counter() - start
            start = time.perf_counter()
            batch(lib, work / "ref", model).wait()
            passes.append((time.perf_counter() - start - single) / (args.scenes - 1))
        skip = statistics.median(passes)
        ok = statistics.median(seconds(work / "ref.json", "OK"))
        own = model_seconds(model)
        rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 2**20  # KiB -> GiB
        holds = lock_holds(locks)
    finally:
        if not args.work:
            shutil.rmtree(work, ignore_errors=True)

    print(f"{args.scenes} scenes, {args.shards} shards of {threads} thread(s) each, {args.kills} killed -9 and "
          f"restarted")
    print(f"  discovery             {discovery:7.2f} s      <= {TARGETS['discovery_s']} s: "
          f"{verdict(discovery <= TARGETS['discovery_s'])}")
    print(f"  SKIP per scene        {1000 * skip:7.1f} ms     <= {TARGETS['skip_ms']} ms: "
          f"{verdict(1000 * skip <= TARGETS['skip_ms'])}")
    overhead = 1000 * (ok - own)
    print(f"  OK per scene          {1000 * ok:7.1f} ms, of which the model {1000 * own:.1f} ms: overhead "
          f"{overhead:.1f} ms <= {TARGETS['ok_overhead_ms']} ms: {verdict(overhead <= TARGETS['ok_overhead_ms'])}")
    print(f"  peak RSS of a process {rss:7.2f} GiB    <= {TARGETS['rss_gb']} GiB: {verdict(rss <= TARGETS['rss_gb'])}")
    print(f"  after the kills: every scene reported once: {verdict(every_scene_once)}; outputs byte-identical "
          f"to one clean process: {verdict(identical)}; no temporaries: {verdict(no_temporaries)}")
    longest, where = holds[0] if holds else (0.0, "no lock taken")
    print(f"  longest lock hold     {longest:7.3f} s      <= {TARGETS['lock_s']} s: {verdict(longest <= TARGETS['lock_s'])} "
          f"({len(holds)} holds; the longest on {Path(where).name}; median {statistics.median(h for h, _ in holds or [(0, '')]):.4f} s)")
    met = (longest <= TARGETS["lock_s"] and discovery <= TARGETS["discovery_s"] and 1000 * skip <= TARGETS["skip_ms"]
           and overhead <= TARGETS["ok_overhead_ms"] and rss <= TARGETS["rss_gb"] and identical and every_scene_once
           and no_temporaries)
    return 0 if met else 1


if __name__ == "__main__":
    sys.exit(main())
