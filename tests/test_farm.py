"""The farm on a real scheduler: the shipped Open Job Description job run by `openjd run` (the
reference runtime of the job format AWS Deadline Cloud runs), and the report merge its last step
uses."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from pxr import Usd

from matfuse_usd.usd.validate import added_errors

from .conftest import EXAMPLES, REPO

pytestmark = pytest.mark.end_to_end  # not in `make test-quick`

TEMPLATE = EXAMPLES / "farm" / "matfuse_batch.openjd.yaml"
BIN = Path(sys.executable).parent


def small_library(root, count=4):
    """`count` example scenes with distinct seeds in two folders."""
    for i in range(count):
        folder = root / ("props" if i % 2 else "sets")
        if not folder.exists():
            for sub in ("requests", "materials"):
                shutil.copytree(EXAMPLES / sub, folder / sub)
        (folder / f"s{i}.usda").write_text((EXAMPLES / "scene.usda").read_text().replace("seed = 7", f"seed = {60 + i}"))
    return root


def openjd_run(lib, out, model, shards=3):
    openjd = BIN / "openjd"
    if not openjd.exists():
        pytest.skip("openjd-cli is not installed (make setup installs it)")
    params = {"Inputs": str(lib), "OutDir": str(out), "ShardCount": shards, "Model": str(model),
              "DeliveryArgs": "--steps 1 --resolution 32 --gltf --backend eager", "MatfuseUsd": str(BIN / "matfuse-usd")}
    # as inline JSON, which carries any path (KEY=VALUE pairs cannot hold a newline)
    args = [openjd, "run", TEMPLATE, "--step", "MergeReports", "--run-dependencies", "-p", json.dumps(params)]
    return subprocess.run([str(a) for a in args], capture_output=True, text=True, cwd=REPO, timeout=900)


def merged(out):
    return {r["scene"]: r for r in json.loads((out / "report.json").read_text())}


def test_the_openjd_job_runs_every_shard_then_merges(tmp_path, tiny_model):
    lib, out = small_library(tmp_path / "lib"), tmp_path / "out"
    check = subprocess.run([str(BIN / "openjd"), "check", str(TEMPLATE)], capture_output=True, text=True)
    assert check.returncode == 0, check.stdout + check.stderr
    run = openjd_run(lib, out, tiny_model)
    assert run.returncode == 0 and "Session ended successfully" in run.stdout, run.stdout[-3000:]
    assert "Chunks run: 4" in run.stdout  # three shards and the merge
    report = merged(out)
    assert sorted(report) == ["props/s1.usda", "props/s3.usda", "sets/s0.usda", "sets/s2.usda"]
    assert {r["status"] for r in report.values()} == {"OK"}
    for scene in report:  # each scene's output, once, conformant, with its glTF delivery
        root = out / Path(scene).with_suffix("") / Path(scene).with_suffix(".usda").name
        assert added_errors(Usd.Stage.Open(str(lib / scene)), Usd.Stage.Open(str(root))) == [], scene
        assert root.with_suffix(".glb").is_file() and root.with_name(f"{root.stem}_thumbnail.png").is_file()
    assert len(list(out.rglob("*.usda"))) == 2 * len(report)  # a root and a materials layer each, nothing more
    assert not list(out.rglob("*.tmp"))

    again = openjd_run(lib, out, tiny_model)
    assert again.returncode == 0, again.stdout[-3000:]
    assert {r["status"] for r in merged(out).values()} == {"SKIP"}


def test_the_openjd_job_passes_hostile_paths_as_data(tmp_path, tiny_model):
    """Paths with spaces, quotes, $(...), backticks, $HOME and unicode reach the command as they are:
    nothing in them runs or expands. A newline reaches it too, and is refused in one line (USD cannot
    write an asset path holding one)."""
    hostile = 'a b "q" \'s\' $(touch PWNED) `touch PWNED2` ${HOME} é'
    lib = small_library(tmp_path / f"lib {hostile}", count=1)
    out = tmp_path / f"out {hostile}"
    run = openjd_run(lib, out, tiny_model, shards=1)
    assert run.returncode == 0 and "Session ended successfully" in run.stdout, run.stdout[-3000:]
    assert sorted(merged(out)) == ["sets/s0.usda"] and (out / "sets" / "s0" / "s0.usda").is_file()
    assert not list(tmp_path.rglob("PWNED*")) and not list(REPO.glob("PWNED*"))
    assert not list(Path.home().glob("PWNED*"))
    newline = openjd_run(lib, tmp_path / "out\nline", tiny_model, shards=1)
    assert newline.returncode != 0 and "a control character (a newline, a tab)" in newline.stdout, newline.stdout[-3000:]
    assert not (tmp_path / "out\nline").exists()


def merge(*args):
    return subprocess.run([sys.executable, "-m", "matfuse_usd.cli", "batch-report", "merge", *map(str, args)],
                          capture_output=True, text=True, cwd=REPO, timeout=120)


def test_merge_gates_on_failed_scenes_and_missing_shards(tmp_path, example_scene):
    one, two = tmp_path / "r1.json", tmp_path / "r2.json"
    one.write_text(json.dumps([{"scene": "a.usda", "status": "OK"}, {"scene": "b.usda", "status": "ERR",
                                                                      "reason": "bad request"}]))
    two.write_text(json.dumps([{"scene": "b.usda", "status": "OK"}, {"scene": "c.usda", "status": "SKIP"}]))
    run = merge(one, two, "--out", tmp_path / "all.json")  # b was re-queued and then succeeded
    assert run.returncode == 0, run.stdout + run.stderr
    assert [r["status"] for r in json.loads((tmp_path / "all.json").read_text())] == ["OK", "OK", "SKIP"]
    assert "3 scenes: 2 OK, 1 skipped, 0 failed" in run.stdout

    run = merge(two, one, "--out", tmp_path / "all.json")  # the last record of a scene wins
    assert run.returncode == 1 and "ERR  b.usda: bad request" in run.stdout

    run = merge(one, tmp_path / "r3.json", "--out", tmp_path / "all.json")
    assert run.returncode == 1 and "r3.json: missing" in run.stdout and "1 report(s) missing" in run.stdout

    malformed = tmp_path / "bad.json"  # a record whose scene is not a name
    malformed.write_text(json.dumps([{"scene": ["a.usda"], "status": "OK"}]))
    run = merge(one, malformed, "--out", tmp_path / "all.json")
    assert run.returncode == 1 and "bad.json: not a batch report" in run.stdout and "Traceback" not in run.stderr

    before = example_scene.read_bytes()
    run = merge(one, "--out", example_scene)
    assert run.returncode == 2 and "not a batch report" in run.stderr and example_scene.read_bytes() == before


def test_what_a_scheduler_sees_of_bad_input(tmp_path, tiny_model):
    cli = [sys.executable, "-m", "matfuse_usd.cli", "batch"]
    missing = subprocess.run([*cli, tmp_path / "no-such-library", "--out", tmp_path / "out", "--model", tiny_model],
                             capture_output=True, text=True, cwd=REPO, timeout=300)
    assert missing.returncode == 1 and "no-such-library: no such file" in missing.stdout
    outside = subprocess.run([*cli, EXAMPLES, "--out", tmp_path / "out", "--shard", "4/4"], capture_output=True,
                             text=True, cwd=REPO, timeout=300)
    assert outside.returncode == 2 and "need 0 <= I < N" in outside.stderr
    if (BIN / "openjd").exists():
        wrong = subprocess.run([str(BIN / "openjd"), "run", str(TEMPLATE), "--step", "Shards", "-p", f"Inputs={EXAMPLES}",
                                "-p", f"OutDir={tmp_path / 'out'}", "-p", "ShardCount=four"],
                               capture_output=True, text=True, timeout=300)
        assert wrong.returncode != 0 and "ShardCount must an integer" in wrong.stdout + wrong.stderr
