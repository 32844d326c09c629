"""The `official` preset has exactly the published checkpoint's architecture."""

import json

import torch

from matfuse_usd.model.checkpoint import convert_official
from matfuse_usd.model.config import official
from matfuse_usd.model.matfuse import MatFuseModel

from .conftest import FIXTURES

MANIFEST = json.loads((FIXTURES / "official" / "manifest-full.json").read_text())
DTYPES = {"float32": torch.float32, "int64": torch.int64, "int32": torch.int32, "float16": torch.float16}


def test_every_manifest_key_maps_onto_the_official_preset():
    with torch.device("meta"):  # shapes only: the full model would take 2 GB
        model = MatFuseModel(official())
        state = {k["key"]: torch.empty(k["shape"], dtype=DTYPES[k["dtype"]]) for k in MANIFEST["keys"]}
    ours = model.state_dict()
    converted = convert_official(state, official(), use_ema=True)  # the manifest holds EMA keys too
    assert set(converted) == set(ours)
    for key, tensor in converted.items():
        assert tuple(tensor.shape) == tuple(ours[key].shape), key


def test_parameter_counts_per_component():
    with torch.device("meta"):
        model = MatFuseModel(official())
    count = lambda m: sum(p.numel() for p in m.parameters())  # noqa: E731
    detail = MANIFEST["counts_detail"]
    assert count(model.vq) == MANIFEST["counts"]["first_stage_model"]["n_parameter_elements"]
    assert count(model.vq.encoders[0]) == detail["first_stage_model"]["encoder_0"]["n_elements"]
    assert count(model.vq.decoder) == detail["first_stage_model"]["decoder"]["n_elements"]
    assert count(model.unet) == MANIFEST["counts"]["model.diffusion_model"]["n_parameter_elements"]
    assert count(model.sketch_encoder) + count(model.palette_encoder) == \
        MANIFEST["counts"]["cond_stage_model"]["n_parameter_elements"]
    bn = sum(b.numel() for b in model.sketch_encoder.buffers())
    assert bn == MANIFEST["counts"]["cond_stage_model"]["n_buffer_elements"]
