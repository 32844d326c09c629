"""Both prompt-tower families behind one interface, loaded from local files only."""

import pytest
import torch

from matfuse_usd.model.conditions import ClipPromptTowers, OfflinePromptTowers
from matfuse_usd.model.config import ConditionConfig

pytestmark = pytest.mark.end_to_end  # not in `make test-quick`


def test_missing_clip_folder_says_what_to_place_where(tmp_path, monkeypatch):
    monkeypatch.delenv(ClipPromptTowers.ENV, raising=False)
    with pytest.raises(FileNotFoundError, match="clip-vit-base-patch16.*MATFUSE_CLIP_DIR"):
        ClipPromptTowers(tmp_path / "nothing").encode_text(["x"])


def save_small_clip(folder, projection_dim=16):
    """A small randomly initialised CLIP saved with transformers, standing in for ViT-B/16."""
    from transformers import CLIPConfig, CLIPImageProcessor, CLIPModel, CLIPProcessor, CLIPTokenizerFast
    from tokenizers import Tokenizer, models, pre_tokenizers

    folder.mkdir(parents=True, exist_ok=True)
    letters = "abcdefghijklmnopqrstuvwxyz"
    symbols = ["<|startoftext|>", "<|endoftext|>", "[UNK]", *letters, *(c + "</w>" for c in letters)]
    vocab = {s: i for i, s in enumerate(symbols)}
    tok = Tokenizer(models.BPE(vocab=vocab, merges=[], unk_token="[UNK]", end_of_word_suffix="</w>"))
    tok.pre_tokenizer = pre_tokenizers.Whitespace()
    tok.save(str(folder / "tokenizer.json"))
    tokenizer = CLIPTokenizerFast(tokenizer_file=str(folder / "tokenizer.json"), bos_token="<|startoftext|>",
                                  eos_token="<|endoftext|>", unk_token="[UNK]", pad_token="<|endoftext|>",
                                  model_max_length=16)  # as ViT-B/16 saves 77
    config = CLIPConfig(text_config=dict(vocab_size=len(vocab), hidden_size=32, intermediate_size=64, num_hidden_layers=1,
                                         num_attention_heads=2, max_position_embeddings=16, eos_token_id=1, bos_token_id=0),
                        vision_config=dict(hidden_size=32, intermediate_size=64, num_hidden_layers=1,
                                           num_attention_heads=2, image_size=32, patch_size=8),
                        projection_dim=projection_dim)
    CLIPModel(config).save_pretrained(folder)
    CLIPProcessor(image_processor=CLIPImageProcessor(size={"shortest_edge": 32}, crop_size=32),
                  tokenizer=tokenizer).save_pretrained(folder)
    return folder


def test_clip_towers_from_a_local_folder(tmp_path):
    save_small_clip(tmp_path / "clip")
    towers = ClipPromptTowers(tmp_path / "clip")
    text = towers.encode_text(["red bricks", ""])
    assert text.shape == (2, 16) and not torch.allclose(text[0], text[1])
    images = torch.rand(2, 3, 64, 64)
    image = towers.encode_image(images)
    assert image.shape == (2, 16)
    torch.testing.assert_close(image.norm(dim=-1), torch.ones(2))  # L2-normalised, as the official image token

    import gc

    from transformers import CLIPModel, CLIPProcessor
    from transformers.models.clip.modeling_clip import CLIPTextEmbeddings, CLIPVisionEmbeddings
    gc.collect()  # each tower is held only while it encodes
    assert not any(isinstance(o, (CLIPTextEmbeddings, CLIPVisionEmbeddings)) for o in gc.get_objects())
    # Each tower on its own gives the whole CLIPModel's features.
    whole, processor = CLIPModel.from_pretrained(tmp_path / "clip"), CLIPProcessor.from_pretrained(tmp_path / "clip")
    with torch.no_grad():
        tokens = processor(text=["red bricks", ""], return_tensors="pt", padding=True)
        features = whole.get_text_features(**tokens)
        torch.testing.assert_close(text, getattr(features, "pooler_output", features), rtol=0, atol=0)
        pixels = processor(images=[i.permute(1, 2, 0).numpy() for i in images], return_tensors="pt", do_rescale=False)
        features = whole.get_image_features(**pixels)
        expected = torch.nn.functional.normalize(getattr(features, "pooler_output", features), dim=-1)
        torch.testing.assert_close(image, expected, rtol=0, atol=0)


def test_offline_towers_use_the_shipped_minilm():
    towers = OfflinePromptTowers(ConditionConfig(prompt_encoder="offline"), context_dim=24)
    feats = towers.sentence_embeddings(["red bricks", "red brick wall", "blue fabric"])
    assert feats.shape == (3, 384)
    sim = torch.nn.functional.cosine_similarity
    assert sim(feats[0:1], feats[1:2]) > sim(feats[0:1], feats[2:3])  # real sentence embeddings
    assert towers.encode_text(["x"]).shape == (1, 24)
    img = towers.encode_image(torch.rand(2, 3, 96, 96))
    torch.testing.assert_close(img.norm(dim=-1), torch.ones(2))


PROMPTLESS = """
import sys
import numpy as np
from matfuse_usd.model.pipeline import MatFusePipeline
from matfuse_usd.request import MaterialRequest
pipe = MatFusePipeline.from_pretrained(sys.argv[1], device="cpu", backend="eager").warm_up(text=False)
maps = pipe(MaterialRequest(palette=((0.8, 0.2, 0.1), (0.1, 0.1, 0.1)), seed=3, steps=2, resolution=32), progress=False)
np.save(sys.argv[2], maps.diffuse)
print("MiniLM loaded" if "matfuse_usd.model.minilm" in sys.modules else "MiniLM not loaded")
"""


def test_a_request_without_a_prompt_never_loads_the_text_tower(tiny_model, tmp_path):
    """The empty prompt's MiniLM features are saved with the model: the same maps as encoding it."""
    import shutil
    import subprocess
    import sys

    import numpy as np

    from matfuse_usd.model.checkpoint import EMPTY_PROMPT_NAME
    from .conftest import REPO

    assert (tiny_model / EMPTY_PROMPT_NAME).is_file()  # save_pretrained wrote it
    older = shutil.copytree(tiny_model, tmp_path / "older")  # a folder saved before there was the file
    (older / EMPTY_PROMPT_NAME).unlink()
    runs = {}
    for name, folder in (("saved", tiny_model), ("older", older)):
        run = subprocess.run([sys.executable, "-c", PROMPTLESS, str(folder), str(tmp_path / f"{name}.npy")],
                             capture_output=True, text=True, cwd=REPO, timeout=600)
        assert run.returncode == 0, run.stderr[-2000:]
        runs[name] = run.stdout.strip()
    assert runs == {"saved": "MiniLM not loaded", "older": "MiniLM loaded"}
    np.testing.assert_array_equal(np.load(tmp_path / "saved.npy"), np.load(tmp_path / "older.npy"))


def test_empty_prompt_features_of_another_shape_are_a_clear_error(tiny_model, tmp_path):
    import shutil

    from safetensors.torch import save_file

    from matfuse_usd.model.checkpoint import EMPTY_PROMPT_NAME, CheckpointError, from_pretrained

    folder = shutil.copytree(tiny_model, tmp_path / "model")
    save_file({"features": torch.zeros(1, 7)}, str(folder / EMPTY_PROMPT_NAME))
    with pytest.raises(CheckpointError, match=f"{EMPTY_PROMPT_NAME}: not the empty prompt's features"):
        from_pretrained(folder)
