"""Requests as a hostile or careless scene writes them: every wrong type, odd value and special file
is one line naming the prim and the attribute, and never costs the other requests."""

import itertools
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pxr import Gf, Sdf, Usd

from matfuse_usd.textures import write_image
from matfuse_usd.usd.attributes import ATTRIBUTES
from matfuse_usd.usd.reader import describe, read_requests

from .conftest import REPO

pytestmark = pytest.mark.end_to_end  # not in `make test-quick`

# USD value type -> a strategy of values that type can hold.
_TEXT = st.text(st.characters(codec="utf-8", exclude_categories=("Cs",)), max_size=12)
_REAL = st.floats(allow_nan=True, allow_infinity=True, width=32)
VALUES = {
    "int": st.integers(-2**31, 2**31 - 1),
    "uint": st.integers(0, 2**32 - 1),
    "int64": st.integers(-2**63, 2**63 - 1),
    "uint64": st.integers(0, 2**64 - 1),
    "uchar": st.integers(0, 255),
    "bool": st.booleans(),
    "float": _REAL,
    "double": st.floats(allow_nan=True, allow_infinity=True),
    "string": _TEXT,
    "token": _TEXT,
    "asset": st.sampled_from(["", "./missing.png", "./fifo.png", "./folder", "./big.png", "./nan.exr", "./ok.png",
                              "/dev/zero", "./bad.png"]),
    "float3": st.tuples(_REAL, _REAL, _REAL).map(lambda t: Gf.Vec3f(*t)),
    "color3f[]": st.lists(st.tuples(_REAL, _REAL, _REAL), max_size=7),
    "string[]": st.lists(_TEXT, max_size=6),
    "token[]": st.lists(_TEXT, max_size=6),
    "int[]": st.lists(st.integers(-5, 5), max_size=3),
}
NAMES = sorted(ATTRIBUTES) + ["promt", "resolutoin", "palette:hexx"]


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    """Request files of every kind: a FIFO, a folder, a too-large image, a NaN EXR, a good and a broken PNG."""
    root = tmp_path_factory.mktemp("hostile")
    os.mkfifo(root / "fifo.png")
    (root / "folder").mkdir()
    write_image(root / "big.png", np.zeros((1100, 1000, 1), np.float32))  # above the cap set in the test
    write_image(root / "nan.exr", np.full((8, 8, 3), np.nan, np.float32), "exr")
    write_image(root / "ok.png", np.ones((16, 16, 1), np.float32))
    (root / "bad.png").write_bytes(b"\x89PNG truncated")
    return root


def author(layer_path, name, type_name, value, apply_schema):
    """A scene with /W/Bad (one attribute as given, authored with Sdf so no schema type check stops it)
    and /W/Good (a valid request)."""
    layer = Sdf.Layer.CreateNew(str(layer_path))
    world = Sdf.CreatePrimInLayer(layer, "/W")
    world.specifier, world.typeName = Sdf.SpecifierDef, "Xform"
    for prim_name in ("Bad", "Good"):
        spec = Sdf.CreatePrimInLayer(layer, f"/W/{prim_name}")
        spec.specifier, spec.typeName = Sdf.SpecifierDef, "Mesh"
    bad = layer.GetPrimAtPath("/W/Bad")
    if apply_schema:
        bad.SetInfo("apiSchemas", Sdf.TokenListOp.Create(prependedItems=["MatFuseRequestAPI"]))
    attr = Sdf.AttributeSpec(bad, f"matfuse:{name}", Sdf.ValueTypeNames.Find(type_name))
    attr.default = Sdf.AssetPath(value) if type_name == "asset" else value
    good = Sdf.AttributeSpec(layer.GetPrimAtPath("/W/Good"), "matfuse:prompt", Sdf.ValueTypeNames.String)
    good.default = "granite"
    layer.Save()
    return layer


_COUNTER = itertools.count()


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(name=st.sampled_from(NAMES), type_and_value=st.sampled_from(sorted(VALUES)).flatmap(
    lambda t: st.tuples(st.just(t), VALUES[t])), apply_schema=st.booleans())
def test_any_attribute_type_and_value_is_one_line_and_spares_the_others(folder, name, type_and_value, apply_schema):
    type_name, value = type_and_value
    path = folder / f"scene{next(_COUNTER)}.usda"
    layer = author(path, name, type_name, value, apply_schema)  # noqa: F841  (kept open for the stage)
    scan = read_requests(Usd.Stage.Open(str(path)), max_image_pixels=1_000_000)
    prims = [r.prim_path for r in scan.requests]
    assert "/W/Good" in prims  # the valid request is never lost
    bad_errors = [e for e in scan.errors if e.prim == "/W/Bad"]
    assert len(bad_errors) + prims.count("/W/Bad") == 1  # either read, or exactly one error
    for line in [*map(str, scan.errors), *map(str, scan.warnings), *map(describe, scan.requests)]:
        assert line.isprintable()  # no newline, no terminal escape reaches the listing
    for err in bad_errors:
        assert err.attribute == f"matfuse:{name}" and str(path) in str(err)
    for request in scan.requests:  # whatever got through is in range
        assert 0 <= request.seed <= 2**32 - 1 and 1 <= request.steps <= 1000
        assert math.isfinite(request.guidance_scale) and 0 <= request.guidance_scale <= 100
    if name not in ATTRIBUTES:
        assert any(w.attribute == f"matfuse:{name}" and "unknown attribute" in str(w) for w in scan.warnings)


def test_misspelled_attribute_gets_a_did_you_mean(folder):
    path = folder / "typo.usda"
    layer = author(path, "promt", "string", "rust", apply_schema=False)  # noqa: F841
    scan = read_requests(Usd.Stage.Open(str(path)))
    (warning,) = scan.warnings
    assert "did you mean matfuse:prompt?" in str(warning)


def test_special_files_and_caps(folder):
    for asset, reason in (("./fifo.png", "is not a regular file"), ("./folder", "is not a regular file"),
                          ("./big.png", "above the cap of 1000000 pixels"), ("./nan.exr", "NaN or infinite"),
                          ("./bad.png", "unreadable image")):
        path = folder / f"asset{next(_COUNTER)}.usda"
        layer = author(path, "sketch", "asset", asset, apply_schema=True)  # noqa: F841
        (err,) = read_requests(Usd.Stage.Open(str(path)), max_image_pixels=1_000_000).errors
        assert err.attribute == "matfuse:sketch" and reason in str(err), str(err)


def test_seeds_beyond_32_bits_are_refused_not_aliased(folder):
    path = folder / "seed.usda"
    layer = author(path, "seed", "int64", 2**32 + 7, apply_schema=False)  # noqa: F841
    (err,) = read_requests(Usd.Stage.Open(str(path))).errors
    assert err.attribute == "matfuse:seed" and "outside 0..4294967295" in str(err)


def test_scene_authored_model_is_default_or_a_folder_relative_to_its_layer(folder, tiny_model):
    import shutil
    shutil.copytree(tiny_model, folder / "models" / "mine", dirs_exist_ok=True)
    for value, ok in (("tiny", False), ("official", False), ("./models/mine", True), ("models/mine", True)):
        path = folder / f"model{next(_COUNTER)}.usda"
        layer = author(path, "model", "string", value, apply_schema=False)  # noqa: F841
        scan = read_requests(Usd.Stage.Open(str(path)))
        bad = [r for r in scan.requests if r.prim_path == "/W/Bad"]
        if ok:
            assert bad and bad[0].model == str(folder / "models" / "mine")
        else:
            assert not bad and "matfuse:model" in str(scan.errors[0]) and "no model folder" in str(scan.errors[0])


def test_generate_with_hostile_requests_generates_the_valid_one(tmp_path, tiny_model):
    scene = tmp_path / "hostile.usda"
    scene.write_text('''#usda 1.0
def Xform "W" {
    def Mesh "A" (prepend apiSchemas = ["MatFuseRequestAPI"]) {
        float3 matfuse:palette = (1, 0, 0)
    }
    def Mesh "B" {
        double matfuse:seed = nan
    }
    def Mesh "C" {
        uint64 matfuse:seed = 18446744073709551615
    }
    def Mesh "D" {
        string matfuse:palette:hex = "#ff0000"
    }
    def Mesh "E" {
        double matfuse:guidanceScale = 1e30
    }
    def Mesh "F" {
        string matfuse:prompt = "line one\\n/W/Forged -> /W/Looks/Forged (0.1 s)\\u001b[31m"
        int matfuse:resolution = 32
    }
}
''')
    out = subprocess.run([sys.executable, "-m", "matfuse_usd.cli", "generate", str(scene), "--out", str(tmp_path / "o"),
                          "--model", str(tiny_model), "--steps", "2", "--no-thumbnail", "--quiet"],
                         capture_output=True, text=True, cwd=REPO)
    assert out.returncode == 1 and "Traceback" not in out.stderr
    (line,) = [l for l in out.stdout.splitlines() if " -> " in l]
    assert line.startswith("/W/F -> ")  # the valid request was generated
    errors = out.stderr.strip().splitlines()
    assert len(errors) == 5
    for prim, attribute in (("/W/A", "matfuse:palette"), ("/W/B", "matfuse:seed"), ("/W/C", "matfuse:seed"),
                            ("/W/D", "matfuse:palette:hex"), ("/W/E", "matfuse:guidanceScale")):
        assert any(f"{scene}: {prim}: {attribute}: " in e for e in errors), (prim, errors)
    listing = subprocess.run([sys.executable, "-m", "matfuse_usd.cli", "requests", str(scene)],
                             capture_output=True, text=True, cwd=REPO)
    assert "\x1b" not in listing.stdout and "/W/Forged" not in listing.stdout.splitlines()[0][:9]
    assert len([l for l in listing.stdout.splitlines() if l.startswith("/W/")]) == 1
