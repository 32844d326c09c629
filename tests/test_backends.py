"""The UNet on ONNX Runtime computes what eager PyTorch does, for each shape and padding mode."""

import os
from pathlib import Path

import pytest
import torch

from matfuse_usd.model.backends import OnnxDecoder, OnnxUNet, resolve_backend
from matfuse_usd.model.config import official, tiny
from matfuse_usd.model.matfuse import MatFuseModel, circular_padding
from matfuse_usd.model.pipeline import MatFusePipeline
from matfuse_usd.request import MaterialRequest

pytestmark = pytest.mark.end_to_end  # not in `make test-quick`


def test_onnx_unet_matches_eager_for_each_shape_and_padding(tmp_path):
    torch.manual_seed(0)
    model = MatFuseModel(tiny()).eval()
    onnx = OnnxUNet(model, cache=tmp_path)
    with torch.no_grad():
        for batch, side in ((2, 8), (3, 12)):
            x, sketch = torch.randn(batch, 12, side, side), torch.randn(batch, 4, side, side)
            t, context = torch.tensor([999, 10, 500][:batch]), torch.randn(batch, 3, 64)
            torch.testing.assert_close(onnx(x, t, sketch, context), model.denoise(x, t, sketch, context),
                                       atol=1e-4, rtol=1e-4)
        with circular_padding(model.unet):  # tileable requests get their own graph
            torch.testing.assert_close(onnx(x, t, sketch, context), model.denoise(x, t, sketch, context),
                                       atol=1e-4, rtol=1e-4)
    assert len(onnx.sessions) == 3


def test_auto_picks_onnx_on_a_cpu_in_fp32_only():
    cpu, cuda = torch.device("cpu"), torch.device("cuda")
    assert resolve_backend("auto", cpu, torch.float32) == "onnx"
    assert resolve_backend("auto", cpu, torch.bfloat16) == "eager"
    assert resolve_backend("auto", cuda, torch.float32) == "eager"
    with torch.device("meta"):  # the official UNet: too large to hold twice for a 1.27x gain
        large = MatFuseModel(official()).unet
    assert resolve_backend("auto", cpu, torch.float32, large) == "eager"
    assert resolve_backend("auto", cpu, torch.float32, MatFuseModel(tiny()).unet) == "onnx"
    with pytest.raises(ValueError, match="onnx backend runs fp32 on the CPU only"):
        resolve_backend("onnx", cuda, torch.float32)
    with pytest.raises(ValueError, match="backend must be one of auto, eager, onnx"):
        resolve_backend("tensorrt", cpu, torch.float32)


def test_a_material_from_either_backend_is_the_same(tiny_model):
    request = MaterialRequest(prompt="moss", palette=((0.2, 0.5, 0.1),), steps=4, seed=9, tileable=True)
    eager = MatFusePipeline.from_pretrained(str(tiny_model), device="cpu", backend="eager")(request, progress=False)
    onnx = MatFusePipeline.from_pretrained(str(tiny_model), device="cpu", backend="onnx")
    assert onnx.backend == "onnx"
    maps = onnx(request, progress=False)
    for name, image in eager.items():
        assert abs(getattr(maps, name) - image).max() < 1e-3, name
    # The decoder went with the UNet, with wrapping convolutions (a graph of their own).
    assert isinstance(onnx._decode, OnnxDecoder) and onnx._decode.sessions
    assert all(key[-1] for key in onnx._decode.sessions)


def test_exported_graphs_are_cached_across_pipelines(tmp_path, monkeypatch):
    """A second process (here: object) runs the cached graph without exporting; a damaged entry is
    exported again; without a writable cache folder it exports to a temporary one."""
    from matfuse_usd.model import backends
    torch.manual_seed(0)
    model = MatFuseModel(tiny()).eval()
    inputs = (torch.randn(2, 12, 8, 8), torch.tensor([500, 500]), torch.randn(2, 4, 8, 8), torch.randn(2, 3, 64))
    with torch.no_grad():
        first = OnnxUNet(model, cache=tmp_path)(*inputs)
        entries = list((tmp_path / "onnx").iterdir())
        assert len(entries) == 1 and (entries[0] / "unet.onnx").is_file()
        # Kept as ONNX Runtime optimised it, for this CPU: opened without optimising, the same numbers.
        assert backends.optimized_path(entries[0] / "unet.onnx").is_file()
        assert torch.equal(backends._session(entries[0] / "unet.onnx", len(inputs))(*inputs), first)
        exports = []
        real_export = backends._export
        monkeypatch.setattr(backends, "_export", lambda *a: exports.append(a) or real_export(*a))
        assert torch.equal(OnnxUNet(model, cache=tmp_path)(*inputs), first)
        assert exports == []
        (entries[0] / "unet.onnx").write_bytes(b"damaged")
        torch.testing.assert_close(OnnxUNet(model, cache=tmp_path)(*inputs), first)
        assert len(exports) == 1
        backends.optimized_path(entries[0] / "unet.onnx").write_bytes(b"damaged")  # the optimised graph is checked too
        torch.testing.assert_close(OnnxUNet(model, cache=tmp_path)(*inputs), first)
        assert len(exports) == 2
        blocked = tmp_path / "file"
        blocked.write_text("not a folder")
        torch.testing.assert_close(OnnxUNet(model, cache=blocked)(*inputs), first)



def test_the_decoder_graph_decodes_as_the_decoder_does_with_either_padding(tmp_path):
    torch.manual_seed(0)
    model = MatFuseModel(tiny()).eval()
    decoder, latent = OnnxDecoder(model, cache=tmp_path), torch.randn(1, 12, 8, 8)
    with torch.no_grad():
        torch.testing.assert_close(decoder(latent), model.vq.decode(latent), atol=1e-4, rtol=1e-4)
        with circular_padding(model.vq.decoder):
            wrapped = model.vq.decode(latent)
            torch.testing.assert_close(decoder(latent), wrapped, atol=1e-4, rtol=1e-4)
    assert not torch.allclose(wrapped, model.vq.decode(latent), atol=1e-3)  # the two graphs differ
    assert len(list((tmp_path / "onnx").glob("*/decoder.optimized.onnx"))) == 2


def test_an_optimised_graph_that_cannot_be_saved_leaves_the_graph_as_exported(tmp_path, monkeypatch):
    from matfuse_usd.model import backends
    torch.manual_seed(0)
    model = MatFuseModel(tiny()).eval()
    latent = torch.randn(1, 12, 8, 8)
    monkeypatch.setattr(backends, "optimized_path", lambda graph: tmp_path / "no-such-folder" / graph.name)
    with torch.no_grad():
        torch.testing.assert_close(OnnxDecoder(model, cache=tmp_path)(latent), model.vq.decode(latent),
                                   atol=1e-4, rtol=1e-4)
    (entry,) = (tmp_path / "onnx").iterdir()
    assert sorted(p.name for p in entry.iterdir()) == ["decoder.onnx", "record.json"]

def test_half_exports_of_killed_processes_are_pruned(tmp_path):
    """A process killed mid-export leaves its temporary folder; the next export removes it, and
    leaves alone the temporary of a process that is still running."""
    import subprocess
    import sys

    from matfuse_usd.textures import temp_path
    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    onnx_dir = tmp_path / "onnx"
    onnx_dir.mkdir()
    live = temp_path(onnx_dir / ("0123" * 8))  # an entry's temporary in this process's name: alive
    dead = Path(str(live).replace(f"-{os.getpid()}.tmp", f"-{int(gone.stdout)}.tmp"))
    for folder in (live, dead):
        folder.mkdir()
        (folder / "unet.onnx").write_bytes(b"half")
    model = MatFuseModel(tiny()).eval()
    inputs = (torch.randn(1, 12, 8, 8), torch.tensor([500]), torch.randn(1, 4, 8, 8), torch.randn(1, 3, 64))
    with torch.no_grad():
        OnnxUNet(model, cache=tmp_path)(*inputs)
    assert live.is_dir() and not dead.exists()
    assert len([p for p in onnx_dir.iterdir() if not p.name.startswith(".")]) == 1


def test_a_planted_graph_is_never_run_and_a_world_writable_cache_is_not_used(tmp_path):
    """An entry whose files are not those its exporter recorded is exported again; a cache folder
    anyone can write is not read at all."""
    import shutil
    import stat

    torch.manual_seed(0)
    model = MatFuseModel(tiny()).eval()
    other = MatFuseModel(tiny()).eval()  # other weights: what a planted graph would compute
    inputs = (torch.randn(1, 12, 8, 8), torch.tensor([500]), torch.randn(1, 4, 8, 8), torch.randn(1, 3, 64))
    with torch.no_grad():
        first = OnnxUNet(model, cache=tmp_path / "ours")(*inputs)
        planted = OnnxUNet(other, cache=tmp_path / "theirs")(*inputs)
        assert not torch.allclose(planted, first)
        (entry,) = (tmp_path / "ours" / "onnx").iterdir()
        (theirs,) = (tmp_path / "theirs" / "onnx").iterdir()
        shutil.copy(theirs / "unet.onnx", entry / "unet.onnx")
        torch.testing.assert_close(OnnxUNet(model, cache=tmp_path / "ours")(*inputs), first)

        shared = tmp_path / "shared"
        (shared / "onnx").mkdir(parents=True)
        (shared / "onnx").chmod(0o777 | stat.S_ISVTX)
        torch.testing.assert_close(OnnxUNet(model, cache=shared)(*inputs), first)
        assert not list((shared / "onnx").iterdir())


def test_the_cache_prunes_only_its_own_entries_and_never_blocks_on_a_record(tmp_path, monkeypatch):
    """A cache folder that also holds someone's folders keeps them, whatever their age; a FIFO in
    place of a record is an entry to export again, not a hang; a group-writable cache is used only
    when the group is trusted."""
    import stat

    from matfuse_usd.model import backends
    onnx_dir = tmp_path / "onnx"
    onnx_dir.mkdir()
    theirs = [onnx_dir / name for name in ("renders", "f" * 32)]
    for folder in theirs:
        folder.mkdir()
        (folder / "frame.exr").write_bytes(b"someone's")
        os.utime(folder, (0, 0))  # the oldest things there
    monkeypatch.setattr(backends, "CACHE_ENTRIES", 1)
    model = MatFuseModel(tiny()).eval()
    inputs = (torch.randn(1, 12, 8, 8), torch.tensor([500]), torch.randn(1, 4, 8, 8), torch.randn(1, 3, 64))
    with torch.no_grad():
        first = OnnxUNet(model, cache=tmp_path)(*inputs)
        (entry,) = [p for p in onnx_dir.iterdir() if p not in theirs]
        (entry / "record.json").unlink()
        os.mkfifo(entry / "record.json")
        torch.testing.assert_close(OnnxUNet(model, cache=tmp_path)(*inputs), first)  # exported again, no hang
        OnnxUNet(model, cache=tmp_path)(torch.randn(1, 12, 16, 16), inputs[1], torch.randn(1, 4, 16, 16), inputs[3])
    assert all((folder / "frame.exr").read_bytes() == b"someone's" for folder in theirs)
    assert len([p for p in onnx_dir.iterdir() if p not in theirs]) == 1  # its own oldest pruned

    group = tmp_path / "group"
    (group / "onnx").mkdir(parents=True)
    (group / "onnx").chmod(0o775)
    with torch.no_grad(), pytest.warns(RuntimeWarning, match="group-writable"):
        torch.testing.assert_close(OnnxUNet(model, cache=group)(*inputs), first)
    assert not list((group / "onnx").iterdir())
    monkeypatch.setenv("MATFUSE_CACHE_SHARED", "1")
    with torch.no_grad():
        torch.testing.assert_close(OnnxUNet(model, cache=group)(*inputs), first)
    assert len(list((group / "onnx").iterdir())) == 1
    assert stat.S_IMODE((group / "onnx").stat().st_mode) == 0o775


def test_jobs_that_probe_together_settle_on_one_record(tmp_path):
    """Farm tasks starting at once on one machine: the first measures, the others read its record
    (a batch's cache keys name the dtype: two tasks that measured apart could key alike requests apart)."""
    import json
    import subprocess
    import sys

    from matfuse_usd.model import devices
    code = "import json; from matfuse_usd.model.devices import probe_bf16; print(json.dumps(probe_bf16()))"
    env = {**os.environ, "MATFUSE_CACHE_DIR": str(tmp_path), "OMP_NUM_THREADS": "1"}
    procs = [subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE, text=True)
             for _ in range(3)]
    found = [json.loads(p.communicate(timeout=300)[0]) for p in procs]
    kept = json.loads((tmp_path / devices.PROBE_NAME).read_text())
    assert found[0] == found[1] == found[2] == kept[devices.probe_key(1)] and len(kept) == 1
