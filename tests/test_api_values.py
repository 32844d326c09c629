"""The API a host calls, given any value: one MatfuseError (a one-line message naming the function
and argument), never another exception, never a USD abort."""

import threading

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pxr import Sdf, Usd

from matfuse_usd import hooks
from matfuse_usd.errors import MatfuseError
from matfuse_usd.job import JobOptions, plan_job
from matfuse_usd.request import MaterialRequest
from matfuse_usd.usd.reader import read_requests, request_prims
from matfuse_usd.usd.scene import open_scene
from matfuse_usd.usd.output_folder import write_output

from .conftest import EXAMPLES, REPO

ANY = st.one_of(st.none(), st.booleans(), st.integers(), st.floats(allow_nan=True), st.text(max_size=20),
                st.binary(max_size=8), st.lists(st.integers(), max_size=3),
                st.dictionaries(st.text(max_size=5), st.integers(), max_size=3), st.just(object()),
                st.builds(Sdf.Layer.CreateAnonymous))
STAGE = open_scene(EXAMPLES / "scene.usda")
CALLS = {
    "validate": lambda v: hooks.validate(v),
    "process stage": lambda v: hooks.process(v, Sdf.Layer.CreateAnonymous()),
    "process layer": lambda v: hooks.process(STAGE, v),
    "process options": lambda v: hooks.process(STAGE, Sdf.Layer.CreateAnonymous(), v) if v is not None else None,
    "JobOptions delivery": lambda v: JobOptions(delivery=v),
    "JobOptions thumbnail_size": lambda v: JobOptions(thumbnail_size=v),
    # A stage without requests: a texture folder that passes is never written into.
    "process texture_dir": lambda v: hooks.process(Usd.Stage.CreateInMemory(), Sdf.Layer.CreateAnonymous(),
                                                   texture_dir=v),
    "read_requests": lambda v: read_requests(v),
    "request_prims": lambda v: request_prims(v),
    "open_scene": lambda v: open_scene(v) if not isinstance(v, str) else None,  # strings: any file name
    "plan_job stage": lambda v: plan_job(v, JobOptions()),
    "plan_job options": lambda v: plan_job(STAGE, v),
    "write_output stage": lambda v: write_output(v, "/nonexistent/out", []),
    "MaterialRequest seed": lambda v: MaterialRequest(seed=v),
    "MaterialRequest palette": lambda v: MaterialRequest(palette=v),
    "MaterialRequest palette colour": lambda v: MaterialRequest(palette=(v,)),
    "MaterialRequest prompt": lambda v: MaterialRequest(prompt=v),
    "MaterialRequest sampler": lambda v: MaterialRequest(sampler=v),
    "MaterialRequest edit_maps": lambda v: MaterialRequest(edit_maps=v),
    "MaterialRequest sketch": lambda v: MaterialRequest(sketch=v),
    "MaterialRequest resolution": lambda v: MaterialRequest(resolution=v),
}


@pytest.mark.parametrize("call", sorted(CALLS))
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(value=ANY)
def test_any_value_is_refused_with_a_matfuse_error(call, value):
    try:
        CALLS[call](value)
    except MatfuseError as err:
        assert "\n" not in str(err)


def test_threads_reading_one_stage_get_the_same_requests():
    """Hosts read requests from worker threads; each thread gets the whole, same answer."""
    expected = [r.prim_path for r in read_requests(STAGE).requests]
    results, errors = [], []

    def read():
        try:
            results.append([r.prim_path for r in read_requests(STAGE).requests])
        except Exception as err:  # noqa: BLE001  (collected and failed on below)
            errors.append(err)
    threads = [threading.Thread(target=read) for _ in range(8)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert not errors and results == [expected] * 8


def test_every_name_the_readme_shows_exists():
    """The README's imports and the dotted names it cites (`matfuse_usd.x.y`) import as written."""
    import importlib
    import re

    readme = (REPO / "README.md").read_text()
    names = set(re.findall(r"`(matfuse_usd(?:\.\w+)+)`", readme))
    for module, imported in re.findall(r"^from (matfuse_usd[\w.]*) import ([\w, ]+)$", readme, re.M):
        names |= {f"{module}.{name.strip()}" for name in imported.split(",")}
    assert len(names) >= 5, names
    for name in sorted(names):
        try:
            importlib.import_module(name)
        except ModuleNotFoundError:
            module, _, attribute = name.rpartition(".")
            assert hasattr(importlib.import_module(module), attribute), name
