"""The farm on Slurm: a one-node cluster (slurmctld + slurmd) started for these tests, the shipped
array script submitted with `sbatch --wait`, and the faults a farm has: a task cancelled while it
writes and then requeued, a task that fails on a bad scene.

The cluster runs with Slurm's `auth/none` (a private cluster of one test process, on its own ports
and folders); a studio's runs with munge. `slurm-wlm` is installed by `make setup`, or here with
apt where it is missing; the tests skip, saying so, only where it cannot be had.
"""

import json
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from .conftest import EXAMPLES, REPO
from .test_farm import small_library

pytestmark = pytest.mark.end_to_end  # not in `make test-quick`

FARM = EXAMPLES / "farm"
BIN = Path(sys.executable).parent


def _have_slurm() -> bool:
    if shutil.which("sbatch") and shutil.which("slurmctld") and shutil.which("slurmd"):
        return True
    if os.geteuid() != 0 or not shutil.which("apt-get"):
        return False
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    for command in (["apt-get", "update"], ["apt-get", "install", "-y", "--no-install-recommends", "slurm-wlm", "munge"]):
        if subprocess.run(command, capture_output=True, env=env, timeout=900).returncode:
            return False
    return bool(shutil.which("sbatch"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def slurm(tmp_path_factory):
    """{env} for the Slurm commands of a one-node cluster; stopped after the module."""
    if not _have_slurm():
        pytest.skip("Slurm (slurm-wlm) is not installed and apt-get cannot install it here")
    root = tmp_path_factory.mktemp("slurm")
    for sub in ("state", "spool", "log"):
        (root / sub).mkdir()
    host = socket.gethostname().split(".")[0]
    cpus = os.cpu_count() or 2
    conf = root / "slurm.conf"
    conf.write_text("\n".join([
        "ClusterName=matfuse-test", "AuthInfo=cred_expire=10", f"SlurmctldHost={host}", f"SlurmctldPort={_free_port()}",
        f"SlurmdPort={_free_port()}", "AuthType=auth/none", "CredType=cred/none", "SlurmUser=root",
        "SlurmdUser=root", f"StateSaveLocation={root / 'state'}", f"SlurmdSpoolDir={root / 'spool'}",
        f"SlurmctldPidFile={root / 'slurmctld.pid'}", f"SlurmdPidFile={root / 'slurmd.pid'}",
        f"SlurmctldLogFile={root / 'log' / 'slurmctld.log'}", f"SlurmdLogFile={root / 'log' / 'slurmd.log'}",
        "ProctrackType=proctrack/linuxproc", "TaskPlugin=task/none", "SelectType=select/cons_tres",
        "SelectTypeParameters=CR_Core", "SchedulerType=sched/builtin",
        "SchedulerParameters=sched_interval=2", "ReturnToService=2", "MpiDefault=none",
        "JobAcctGatherType=jobacct_gather/none", "AccountingStorageType=accounting_storage/none",
        "SlurmctldTimeout=30", "SlurmdTimeout=30", "InactiveLimit=0", "MinJobAge=600", "KillWait=5",
        f"NodeName={host} CPUs={cpus} State=UNKNOWN",
        f"PartitionName=main Nodes={host} Default=YES MaxTime=INFINITE State=UP OverSubscribe=FORCE:4", ""]))
    env = {**os.environ, "SLURM_CONF": str(conf)}
    daemons = [subprocess.Popen(["slurmctld", "-D", "-i"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)]
    time.sleep(1)
    daemons.append(subprocess.Popen(["slurmd", "-D", "-N", host], env=env, stdout=subprocess.DEVNULL,
                                    stderr=subprocess.STDOUT))
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            state = subprocess.run(["sinfo", "-h", "-o", "%t"], env=env, capture_output=True, text=True).stdout.strip()
            if state.startswith("idle"):
                break
            time.sleep(0.5)
        else:
            pytest.fail(f"the test cluster did not start: {(root / 'log' / 'slurmctld.log').read_text()[-2000:]}")
        yield env
    finally:
        for daemon in daemons:
            daemon.terminate()
        for daemon in daemons:
            try:
                daemon.wait(timeout=30)
            except subprocess.TimeoutExpired:
                daemon.kill()


def job_env(slurm, lib, out, model, args="--steps 1 --resolution 32 --no-thumbnail --backend eager"):
    return {**slurm, "INPUTS": str(lib), "OUT": str(out), "MODEL": str(model), "BATCH_ARGS": args,
            "MATFUSE_USD": str(BIN / "matfuse-usd")}


def sbatch(env, *args):
    return subprocess.run(["sbatch", "--parsable", *map(str, args)], env=env, capture_output=True, text=True,
                          cwd=REPO, timeout=900)


def job_state(env, job):
    text = subprocess.run(["scontrol", "show", "job", str(job)], env=env, capture_output=True, text=True).stdout
    return dict(field.split("=", 1) for field in text.split() if "=" in field)


def merged(out):
    return {r["scene"]: r["status"] for r in json.loads((out / "report.json").read_text())}


def scene_outputs(out):
    return sorted(p.relative_to(out).as_posix() for p in out.rglob("*.usda") if ".materials." not in p.name)


def test_an_array_job_then_its_merge(slurm, tmp_path, tiny_model):
    lib, out = small_library(tmp_path / "lib"), tmp_path / "out"
    env = job_env(slurm, lib, out, tiny_model)
    logs = tmp_path / "logs"
    logs.mkdir()
    array = sbatch(env, "--wait", "--array=0-1", f"--output={logs}/%a.log", FARM / "slurm_batch.sh")
    assert array.returncode == 0, array.stderr + "".join(p.read_text() for p in logs.iterdir())
    job = array.stdout.strip().split(";")[0]
    merge = sbatch({**env, "SHARDS": "2"}, "--wait", f"--dependency=afterany:{job}", f"--output={logs}/merge.log",
                   FARM / "slurm_merge.sh")
    assert merge.returncode == 0, (logs / "merge.log").read_text()
    assert merged(out) == {"props/s1.usda": "OK", "props/s3.usda": "OK", "sets/s0.usda": "OK", "sets/s2.usda": "OK"}
    assert scene_outputs(out) == ["props/s1/s1.usda", "props/s3/s3.usda", "sets/s0/s0.usda", "sets/s2/s2.usda"]

    again = sbatch(env, "--wait", "--array=0-1", f"--output={logs}/again_%a.log", FARM / "slurm_batch.sh")
    assert again.returncode == 0
    assert sbatch({**env, "SHARDS": "2"}, "--wait", f"--output={logs}/merge2.log", FARM / "slurm_merge.sh").returncode == 0
    assert set(merged(out).values()) == {"SKIP"}


def test_a_cancelled_task_requeued_finishes_and_a_bad_scene_fails_its_task(slurm, tmp_path, tiny_model):
    lib, out = small_library(tmp_path / "lib", count=5), tmp_path / "out"
    (lib / "sets" / "broken.usda").write_text((EXAMPLES / "scene.usda").read_text().replace(
        "int matfuse:seed = 1", "int matfuse:seed = 1\n        int matfuse:resolution = 100"))
    env = job_env(slurm, lib, out, tiny_model, args="--steps 10 --resolution 32 --no-thumbnail --backend eager")
    logs = tmp_path / "logs"
    logs.mkdir()
    job = sbatch(env, "--array=0-1", f"--output={logs}/%a.log", FARM / "slurm_batch.sh").stdout.strip()
    # Cancel task 0 once it has written a scene and is at work on the next.
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and "OK " not in _read(logs / "0.log"):
        time.sleep(0.3)
    assert "OK " in _read(logs / "0.log"), _read(logs / "0.log")
    subprocess.run(["scancel", f"{job}_0"], env=env, check=True)
    deadline = time.monotonic() + 120
    while job_state(env, f"{job}_0").get("JobState") not in ("CANCELLED", "COMPLETED", "FAILED") \
            and time.monotonic() < deadline:
        time.sleep(0.3)
    assert job_state(env, f"{job}_0")["JobState"] == "CANCELLED"
    # Slurm holds a requeued task for the credential lifetime (cred_expire, 10 s in this cluster):
    # started sooner, slurmd refuses it as a revoked job and it FAILS without running.
    subprocess.run(["scontrol", "requeue", f"{job}_0"], env=env, check=True)
    wait = subprocess.run(["srun", f"--dependency=afterany:{job}", "--output=/dev/null", "true"], env=env, timeout=900)
    assert wait.returncode == 0
    states = {i: job_state(env, f"{job}_{i}") for i in (0, 1)}
    # The broken scene's shard is FAILED with exit 1; the other shard (requeued) COMPLETED.
    broken = 0 if "broken.usda" in _read(logs / "0.log") else 1
    assert states[broken]["JobState"] == "FAILED" and states[broken]["ExitCode"] == "1:0", states
    assert states[1 - broken]["JobState"] == "COMPLETED", states

    merge = sbatch({**env, "SHARDS": "2"}, "--wait", f"--output={logs}/merge.log", FARM / "slurm_merge.sh")
    assert merge.returncode != 0  # the publish gate: a scene failed
    report = merged(out)
    assert report.pop("sets/broken.usda") == "ERR"
    # The requeued task reports what it wrote before the cancel SKIP (up to date), the rest OK.
    assert set(report.values()) <= {"OK", "SKIP"} and "SKIP" in report.values() and len(report) == 5
    # Its good requests are delivered too (the scene reports ERR for its bad one).
    assert len(scene_outputs(out)) == 6 and "sets/broken/broken.usda" in scene_outputs(out)
    assert not list(out.rglob("*.tmp"))
    done = [line.split()[1] for log in ("0.log", "1.log") for line in _read(logs / log).splitlines()
            if line.startswith("OK ")]
    assert sorted(done) == sorted(report), done  # every scene generated exactly once


def _read(path):
    return path.read_text() if path.exists() else ""
