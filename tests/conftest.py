import json
import os
import shutil
from pathlib import Path

import pytest

import matfuse_usd  # noqa: F401  (registers the schema before any stage opens)

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("MATFUSE_SHARED", REPO.parent / "shared"))
FIXTURES = SHARED / "fixtures"
USD_WG = FIXTURES / "usd-wg"
EXAMPLES = REPO / "examples"
TEAPOT = USD_WG / "full_assets" / "Teapot" / "Teapot.usd"
VEHICLES = USD_WG / "full_assets" / "Vehicles" / "USD_Mini_Car_Kit" / "assets" / "vehicles" / "vehicleVariants.usda"
TEXCOORD = USD_WG / "test_assets" / "TextureCoordinateTest" / "TextureCoordinateTest.usda"


@pytest.fixture(scope="session", autouse=True)
def private_cache(tmp_path_factory):
    """Exported ONNX graphs go to a cache of this test session's own (its subprocesses inherit it)."""
    os.environ["MATFUSE_CACHE_DIR"] = str(tmp_path_factory.mktemp("cache"))


@pytest.fixture
def example_scene(tmp_path) -> Path:
    """A private copy of the examples folder (scene, request files, material folders)."""
    dst = tmp_path / "examples"
    shutil.copytree(EXAMPLES, dst, ignore=shutil.ignore_patterns("*.py", "__pycache__"))
    return dst / "scene.usda"


@pytest.fixture(scope="session")
def tiny_model(tmp_path_factory) -> Path:
    """A randomly initialised `tiny` model folder: exercises every code path, generates noise."""
    import torch

    from matfuse_usd.model.checkpoint import save_pretrained
    from matfuse_usd.model.config import tiny
    from matfuse_usd.model.matfuse import MatFuseModel
    torch.manual_seed(0)
    return save_pretrained(MatFuseModel(tiny()), tmp_path_factory.mktemp("model") / "tiny")


def uneven_tiny_config(embed_dim=(4, 3, 2, 1)):
    """tiny() with one latent width per map; the UNet's channels follow the latent's."""
    from matfuse_usd.model.config import MatFuseConfig, tiny
    config = tiny().to_dict()
    latent = sum(embed_dim)
    config["vq"]["embed_dim"] = list(embed_dim)
    config["unet"].update(in_channels=latent + config["conditions"]["sketch_channels"], out_channels=latent)
    return MatFuseConfig.from_dict(config)


def real_subset(folder, families=("brick", "fabric")):
    """A real-pbr folder of the scans of a few families (their manifest entries, their files)."""
    entries = [e for e in json.loads((FIXTURES / "real-pbr" / "manifest.json").read_text()) if e["family"] in families]
    folder.mkdir()
    for e in entries:
        shutil.copytree(FIXTURES / "real-pbr" / e["folder"], folder / e["folder"])
    (folder / "manifest.json").write_text(json.dumps(entries))
    return folder
