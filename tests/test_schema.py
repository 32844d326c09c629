import subprocess
import sys

import pytest
from pxr import Usd

import matfuse_usd
from matfuse_usd.usd import schema

from .conftest import REPO

pytestmark = pytest.mark.end_to_end  # not in `make test-quick`


def test_schema_registered_on_import():
    assert schema.is_registered()
    definition = Usd.SchemaRegistry().FindAppliedAPIPrimDefinition("MatFuseRequestAPI")
    names = set(definition.GetPropertyNames())
    assert {"matfuse:prompt", "matfuse:palette", "matfuse:palette:hex", "matfuse:sketch", "matfuse:image",
            "matfuse:seed", "matfuse:resolution", "matfuse:steps", "matfuse:guidanceScale",
            "matfuse:tileable", "matfuse:model", "matfuse:edit:source", "matfuse:edit:maps",
            "matfuse:edit:mask"} <= names
    stage = Usd.Stage.CreateInMemory()
    prim = stage.DefinePrim("/Box", "Mesh")
    prim.ApplyAPI("MatFuseRequestAPI")
    assert prim.HasAPI("MatFuseRequestAPI")
    assert prim.GetAttribute("matfuse:resolution").Get() == 256  # fallbacks from the schema
    assert prim.GetAttribute("matfuse:guidanceScale").Get() == 5.0
    assert prim.GetAttribute("matfuse:tileable").Get() is True
    assert matfuse_usd.__version__


def test_schema_found_after_non_editable_install(tmp_path):
    """`pip install .` (no editable links) must ship the plug-in inside the package."""
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
                    "--target", str(target), str(REPO)], check=True, cwd=tmp_path)
    assert (target / "matfuse_usd" / "schemas" / "plugInfo.json").is_file()
    probe = ("import matfuse_usd, pxr.Usd as U; "
             "assert matfuse_usd.__file__.startswith(%r), matfuse_usd.__file__; "
             "assert U.SchemaRegistry().FindAppliedAPIPrimDefinition('MatFuseRequestAPI'); print('ok')"
             % str(target))
    out = subprocess.run([sys.executable, "-c", probe], env={"PYTHONPATH": str(target), "PATH": "/usr/bin:/bin"},
                         cwd=tmp_path, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


def test_the_schema_declares_the_request_defaults():
    """MaterialRequest holds the defaults; the schema's fallbacks (what a DCC shows) are the same."""
    from dataclasses import fields

    from matfuse_usd.request import MaterialRequest
    definition = Usd.SchemaRegistry().FindAppliedAPIPrimDefinition("MatFuseRequestAPI")
    defaults = {f.name: f.default for f in fields(MaterialRequest)}
    attributes = {"prompt": "prompt", "image:mode": "image_mode", "seed": "seed", "resolution": "resolution",
                  "extent": "extent", "steps": "steps", "sampler": "sampler", "guidanceScale": "guidance_scale",
                  "tileable": "tileable", "model": "model"}
    declared = {name: definition.GetAttributeFallbackValue(f"matfuse:{name}") for name in attributes}
    assert declared == {name: defaults[field] for name, field in attributes.items()}
