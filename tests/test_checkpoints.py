import json
import subprocess
import sys

import pytest
import torch

from matfuse_usd.model.checkpoint import (CheckpointError, from_pretrained, load_state, read_checkpoint,
                                          save_pretrained)
from matfuse_usd.model.config import MatFuseConfig, tiny
from matfuse_usd.model.matfuse import MatFuseModel

from .conftest import FIXTURES

pytestmark = pytest.mark.end_to_end  # not in `make test-quick`

OFFICIAL = FIXTURES / "official"


class RunsACommand:
    """Unpickling this with plain pickle would run a shell command."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        import os
        return (os.system, (f"touch {self.marker}",))


class LightningCallbackLike:
    def __init__(self):
        self.monitor = "val/loss"


def test_pickled_code_is_never_run(tmp_path):
    marker = tmp_path / "pwned"
    state = read_checkpoint(OFFICIAL / "tiny-official.ckpt")
    ckpt = tmp_path / "evil.ckpt"
    torch.save({"state_dict": state, "callbacks": {"x": RunsACommand(marker)},
                "hyper_parameters": LightningCallbackLike(), "epoch": 3}, ckpt)
    loaded = read_checkpoint(ckpt)
    assert not marker.exists()
    assert loaded.keys() == state.keys()
    # The same file really would run the command under an unrestricted load.
    torch.load(ckpt, weights_only=False)
    assert marker.exists()


def test_state_dict_needing_more_than_tensors_is_refused(tmp_path):
    ckpt = tmp_path / "odd.ckpt"
    torch.save({"state_dict": {"w": torch.zeros(2), "hook": LightningCallbackLike()}}, ckpt)
    with pytest.raises(CheckpointError, match="non-tensor entries.*hook"):
        read_checkpoint(ckpt)


def test_save_and_load_pretrained(tmp_path):
    torch.manual_seed(0)
    model = MatFuseModel(tiny())
    folder = save_pretrained(model, tmp_path / "m")
    assert sorted(p.name for p in folder.iterdir()) == ["config.json", "empty_prompt.safetensors", "model.safetensors"]
    modes = {p.name: p.stat().st_mode & 0o777 for p in folder.iterdir()}
    assert modes["model.safetensors"] == modes["config.json"] == modes["empty_prompt.safetensors"]  # the umask's
    # (safetensors alone gives 0600)
    again = from_pretrained(folder)
    for k, v in model.state_dict().items():
        assert torch.equal(v, again.state_dict()[k]), k
    assert json.loads((folder / "config.json").read_text())["vq"]["n_embed"] == 64


def test_missing_extra_and_mismatched_keys_are_listed(tmp_path):
    model = MatFuseModel(tiny())
    state = dict(model.state_dict())
    state.pop("vq.post_quant_conv.bias")
    state["surplus.weight"] = torch.zeros(1)
    with pytest.raises(CheckpointError, match=r"1 missing keys \(vq.post_quant_conv.bias\).*1 unexpected keys \(surplus"):
        load_state(model, state, "x")
    other = MatFuseConfig.from_dict({**tiny().to_dict(), "vq": {**tiny().to_dict()["vq"], "n_embed": 32}})
    save_pretrained(MatFuseModel(tiny()), tmp_path / "m")
    other.save(tmp_path / "m" / "config.json")
    with pytest.raises(CheckpointError, match="config does not match the weights"):
        from_pretrained(tmp_path / "m")


def test_unknown_config_keys_are_an_error(tmp_path):
    save_pretrained(MatFuseModel(tiny()), tmp_path / "m")
    data = json.loads((tmp_path / "m" / "config.json").read_text())
    data["vq"]["colour"] = 1
    (tmp_path / "m" / "config.json").write_text(json.dumps(data))
    with pytest.raises(CheckpointError, match="unknown VQConfig keys: colour"):
        from_pretrained(tmp_path / "m")


def test_convert_checkpoint_cli(tmp_path):
    out = subprocess.run([sys.executable, "-m", "matfuse_usd.cli", "convert-checkpoint",
                          str(OFFICIAL / "tiny-official.ckpt"), "--config", str(OFFICIAL / "tiny-config.json"),
                          "--out", str(tmp_path / "model")], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    model = from_pretrained(tmp_path / "model")
    assert model.config.unet.model_channels == 32 and model.config.conditions.prompt_encoder == "clip"
    # The default preset is the full official model: the tiny checkpoint does not fit it, and says so.
    out = subprocess.run([sys.executable, "-m", "matfuse_usd.cli", "convert-checkpoint",
                          str(OFFICIAL / "tiny-official.ckpt"), "--out", str(tmp_path / "bad")],
                         capture_output=True, text=True)
    assert out.returncode == 1 and "shape mismatches" in out.stderr and len(out.stderr.strip().splitlines()) == 1


def test_lazy_encoders_are_read_at_the_first_encode_or_save(tmp_path):
    """Generation never reads the VQ encoders; an edit or a save reads them, unchanged."""
    torch.manual_seed(2)
    folder = save_pretrained(MatFuseModel(tiny()), tmp_path / "m")
    eager = from_pretrained(folder)
    lazy = from_pretrained(folder, lazy_encoders=True)
    assert lazy.vq._read_encoders is not None
    maps = torch.rand(1, 12, 32, 32) * 2 - 1
    with torch.no_grad():
        assert torch.equal(lazy.to_latent(maps), eager.to_latent(maps))
    assert lazy.vq._read_encoders is None
    saved = from_pretrained(folder, lazy_encoders=True).state_dict()
    assert all(torch.equal(saved[k], v) for k, v in eager.state_dict().items())

    half = save_pretrained(MatFuseModel(tiny()), tmp_path / "half", dtype=torch.float16)  # as the shipped model
    assert from_pretrained(half, lazy_encoders=True).unet.conv_in.weight.dtype == torch.float32

    stale = from_pretrained(folder, lazy_encoders=True)
    save_pretrained(MatFuseModel(tiny()), folder)  # replaced while loaded (a new file, renamed in)
    for _ in range(2):  # and again: never the uninitialised weights
        with pytest.raises(CheckpointError, match="changed since the model was loaded"):
            stale.to_latent(maps)


def test_a_bf16_load_holds_the_unet_convolutions_in_bf16_and_the_rest_as_saved(tmp_path):
    torch.manual_seed(3)
    folder = save_pretrained(MatFuseModel(tiny()), tmp_path / "m")
    full = from_pretrained(folder).state_dict()
    for lazy in (False, True):
        state = from_pretrained(folder, lazy_encoders=lazy, dtype=torch.bfloat16).state_dict()
        low = {k for k, v in state.items() if v.dtype == torch.bfloat16}
        assert "unet.conv_in.weight" in low and "unet.conv_in.bias" in low
        assert "unet.down_blocks.0.attentions.0.transformer_blocks.0.attn2.to_k.weight" in low
        assert all(k.startswith("unet.") for k in low)  # the VQ, the encoders and the norms as saved
        assert state["unet.conv_norm_out.weight"].dtype == torch.float32
        assert all(torch.equal(state[k], full[k].to(state[k].dtype)) for k in full if k in state)


def test_an_int8_load_quantizes_the_transformer_linears_as_the_pipeline_does(tmp_path):
    from matfuse_usd.model.int8 import Int8Linear, quantize_linears
    torch.manual_seed(4)
    folder = save_pretrained(MatFuseModel(tiny()), tmp_path / "m")
    reference = from_pretrained(folder)
    quantize_linears(reference.unet)
    x, t, context = torch.randn(2, 16, 8, 8), torch.tensor([10, 900]), torch.randn(2, 3, 64)
    with torch.no_grad():
        expected = reference.unet(x, t, context).sample
        for lazy in (False, True):
            model = from_pretrained(folder, lazy_encoders=lazy, int8=True)
            layers = [m for m in model.unet.modules() if isinstance(m, Int8Linear)]
            assert len(layers) == sum(isinstance(m, Int8Linear) for m in reference.unet.modules()) > 0
            assert torch.equal(model.unet(x, t, context).sample, expected)
