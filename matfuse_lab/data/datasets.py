"""Training datasets: the official MatFuse folder layout, MatSynth folders, procedural samples.

Each item is a dict: `maps` (12, S, S) in [-1, 1], `caption` str, `palette` (5, 3), `sketch`
(1, S, S), `image` (3, S, S) a render for image prompts; procedural crops also carry `density`.
Random crops and flips (flips negate the normal map's matching component, so the surface stays
the same surface).
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from matfuse_usd.errors import MatfuseError
from matfuse_usd.palette_sketch import extract_palette, extract_sketch, pad_palette
from matfuse_usd.maps import MaterialMaps, linear_to_srgb, srgb_to_linear
from matfuse_usd.textures import READ_EXTENSIONS, TextureError, read_image, read_maps
from . import procedural

log = logging.getLogger(__name__)


class DatasetError(MatfuseError):
    pass


def augment(item: dict, rng: np.random.Generator, crop: int | None, flip: bool = True,
            keys: tuple[str, ...] = ("maps", "sketch", "image")) -> dict:
    """Random crop (all images alike) and flips; horizontal flip negates normal x, vertical negates y."""
    maps = item["maps"]
    size = maps.shape[-1]
    if crop and crop < size:
        y, x = (int(v) for v in rng.integers(0, size - crop + 1, 2))
        item = {**item, **{k: item[k][..., y:y + crop, x:x + crop] for k in keys}}
    if flip:
        out = dict(item)
        if rng.random() < 0.5:
            out.update({k: out[k].flip(-1) for k in keys})
            out["maps"] = out["maps"].clone()
            out["maps"][3] = -out["maps"][3]
        if rng.random() < 0.5:
            out.update({k: out[k].flip(-2) for k in keys})
            out["maps"] = out["maps"].clone()
            out["maps"][4] = -out["maps"][4]
        item = out
    return item


def _item(maps: MaterialMaps, caption: str, palette, sketch, image) -> dict:
    return {"maps": torch.from_numpy(maps.to_packed()), "caption": caption,
            "palette": torch.from_numpy(pad_palette(palette).astype(np.float32)),
            "sketch": torch.from_numpy(np.asarray(sketch, np.float32))[None],
            "image": torch.from_numpy(np.asarray(image, np.float32)).permute(2, 0, 1).contiguous()}


class _Augmented(Dataset):
    def __init__(self, crop: int | None, flip: bool, seed: int):
        self.crop, self.flip, self.seed, self.epoch = crop, flip, seed, 0

    def set_epoch(self, epoch: int):
        self.epoch = epoch

    def __getitem__(self, index):
        rng = np.random.default_rng([self.seed, self.epoch, index])
        return augment(self.load(index), rng, self.crop, self.flip)


class ProceduralDataset(_Augmented):
    """Procedural samples for the given seeds, generated on the fly (or cached in memory)."""

    def __init__(self, seeds, size: int = 256, crop: int | None = None, flip: bool = True, cache: bool = True,
                 variants: bool = False):
        super().__init__(crop, flip, seed=0)
        self.seeds, self.size, self._cache = list(seeds), size, {} if cache else None
        self.variants = variants  # adjectives, hues and relief named in the captions (data/variants.py)

    def __len__(self):
        return len(self.seeds)

    def load(self, index):
        if self._cache is not None and index in self._cache:
            return self._cache[index]
        s = procedural.generate(self.seeds[index], self.size, variants=self.variants)
        item = _item(s.maps, s.caption, s.palette, s.sketch, s.renders[0])
        item["family"] = s.family
        if self._cache is not None:
            self._cache[index] = item
        return item


class ProceduralCropsDataset(_Augmented):
    """Procedural materials seen closer: seed i rendered at densities[i % len] x `size` px, `crops`
    crops of `size` px each (item["density"]: output pixels per native pixel)."""

    def __init__(self, seeds, densities, crops: int, size: int = 256, flip: bool = True):
        super().__init__(None, flip, seed=1)
        self.seeds, self.densities, self.crops, self.size = list(seeds), list(densities), crops, size
        self._seed_items: tuple[int, list[dict]] | None = None  # the last seed's crops: one render each

    def __len__(self):
        return len(self.seeds) * self.crops

    def density(self, index: int) -> int:
        return self.densities[(index // self.crops) % len(self.densities)]

    def load(self, index):
        seed = self.seeds[index // self.crops]
        if self._seed_items is None or self._seed_items[0] != seed:
            samples = procedural.generate_crops(seed, self.density(index), self.crops, self.size)
            items = [_item(s.maps, s.caption, s.palette, s.sketch, s.renders[0]) for s in samples]
            for item, s in zip(items, samples):
                item.update(family=s.family, density=float(self.density(index)))
            self._seed_items = (seed, items)
        return self._seed_items[1][index % self.crops]


class FolderDataset(_Augmented):
    """One material per subfolder. `layout` "matfuse": diffuse/normal/roughness/specular (+ sketch.png,
    renders/, metadata.json with tags and palette). "matsynth": basecolor/normal/roughness/metallic,
    converted to the specular workflow (diffuse = base (1 - m), F0 = lerp(0.04, base, m), in linear)."""

    def __init__(self, root: str | Path, layout: str = "matfuse", crop: int | None = None, flip: bool = True):
        super().__init__(crop, flip, seed=0)
        self.root, self.layout = Path(root), layout
        if layout not in ("matfuse", "matsynth"):
            raise DatasetError(f"unknown dataset layout {layout!r} (matfuse or matsynth)")
        folders = sorted(p for p in self.root.iterdir() if p.is_dir()) if self.root.is_dir() else []
        self.items = []
        for folder in folders:
            try:
                self.items.append(self._read(folder))
            except (TextureError, DatasetError, ValueError, OSError) as err:
                log.warning("skipping %s: %s", folder, err)
        if not self.items:
            raise DatasetError(f"{self.root}: no usable {layout} materials")

    def __len__(self):
        return len(self.items)

    def load(self, index):
        return self.items[index]

    def _read(self, folder: Path) -> dict:
        maps = read_maps(folder) if self.layout == "matfuse" else _matsynth_maps(folder)
        h, w = maps.resolution
        if h != w:
            raise DatasetError(f"{folder}: maps are {w}x{h}, not square")
        meta_file = folder / "metadata.json"
        meta = json.loads(meta_file.read_text()) if meta_file.is_file() else {}
        renders = sorted((folder / "renders").glob("*.png")) if (folder / "renders").is_dir() else []
        image = read_image(renders[0])[..., :3] if renders else maps.diffuse
        if image.shape[:2] != (h, w):
            raise DatasetError(f"{renders[0]}: render size differs from the maps")
        sketch_file = folder / "sketch.png"
        sketch = (read_image(sketch_file)[..., 0] > 0.5).astype(np.float32) if sketch_file.is_file() \
            else extract_sketch(image)
        palette = meta.get("palette") or extract_palette(maps.diffuse)
        caption = meta.get("caption") or " ".join(meta.get("tags", []))
        return _item(maps, caption, palette, sketch, image)


def _matsynth_maps(folder: Path) -> MaterialMaps:
    def find(name):
        for ext in READ_EXTENSIONS:
            if (folder / f"{name}{ext}").is_file():
                return read_image(folder / f"{name}{ext}")
        raise DatasetError(f"{folder}: no {name} map")
    base = srgb_to_linear(find("basecolor")[..., :3])
    metallic = find("metallic")[..., :1]
    diffuse = linear_to_srgb(base * (1 - metallic))
    specular = linear_to_srgb(0.04 * (1 - metallic) + base * metallic)
    return MaterialMaps(diffuse=diffuse, normal=find("normal")[..., :3], roughness=find("roughness")[..., :1],
                        specular=specular)


class RealPBRDataset(Dataset):
    """Real scans (fixtures/real-pbr) in the specular workflow, `length` items over `materials` in
    turn: each a `size`^2 crop spanning `size` to `zoom` x `size` scan pixels (several scales),
    turned and mirrored with its normals, drawn anew each epoch (`set_epoch`). `crop` and `flip` as
    the other datasets' (a further random crop of the item; flips are already drawn). `conditions`
    False: items hold the maps (and caption) alone, for a VQ, which reads nothing else (the palette's
    clustering is most of an item's cost). `metal_tints`: the probability that a crop's metal takes
    another tint (real_pbr.tint_metal; for a VQ: the caption still names the scan's colour)."""

    def __init__(self, materials, length: int | None = None, size: int = 256, zoom: float = 2.0,
                 crop: int | None = None, seed: int = 0, conditions: bool = True, metal_tints: float = 0.0):
        from .real_pbr import real_caption
        self.materials, self.size, self.zoom, self.crop, self.seed, self.epoch = materials, size, zoom, crop, seed, 0
        self.conditions, self.metal_tints = conditions, metal_tints
        self.length = length or len(materials)
        self.captions = [real_caption(m) for m in materials]

    def set_epoch(self, epoch: int):
        self.epoch = epoch

    def __len__(self):
        return self.length

    def load(self, index):
        """The item of epoch 0 (what an LDM run encodes once)."""
        return RealPBRDataset.__getitem__(self, index, epoch=0)

    def __getitem__(self, index, epoch: int | None = None):
        from matfuse_usd.render.svbrdf import render, sample_lighting
        from .real_pbr import sample_crop, specular_workflow, tint_metal
        rng = np.random.default_rng([self.seed, self.epoch if epoch is None else epoch, index, 7])
        which = index % len(self.materials)
        cut = sample_crop(self.materials[which], rng, self.size, self.zoom, exposure=False)
        if self.metal_tints and rng.random() < self.metal_tints:  # drawn only when asked: older runs' crops stay
            cut["color"] = tint_metal(cut["color"], cut["metalness"], rng)
        maps = specular_workflow(cut["color"], cut["normal"], cut["roughness"], cut["metalness"])
        if not self.conditions:
            item = {"maps": torch.from_numpy(maps.to_packed()), "caption": self.captions[which]}
            return augment(item, rng, self.crop, flip=False, keys=("maps",))
        light, view, power = sample_lighting(1, torch.Generator().manual_seed(int(rng.integers(2**31))))
        image = render(torch.from_numpy(maps.to_packed())[None], light, view, power, ambient=0.05)[0]
        item = _item(maps, self.captions[which], extract_palette(maps.diffuse),
                     extract_sketch(image.permute(1, 2, 0).numpy()), image.permute(1, 2, 0).numpy())
        item["family"] = self.materials[which].family
        return augment(item, rng, self.crop, flip=False)


class MixedDataset(Dataset):
    """`first` and `second` interleaved so that `share` of the items come from `second`, each part
    indexed round-robin: long enough to hold every item of both at least once. Epochs pass to both."""

    def __init__(self, first, second, share: float):
        if not 0 < share < 1:
            raise DatasetError(f"a mixed dataset's share is between 0 and 1 (both parts), not {share}")
        self.first, self.second, self.share = first, second, share
        self.length = max(round(len(first) / (1 - share)), math.ceil(len(second) / share))

    def set_epoch(self, epoch: int):
        for part in (self.first, self.second):
            part.set_epoch(epoch)

    def __len__(self):
        return self.length

    def load(self, index):
        return self._part(index, "load")

    def __getitem__(self, index):
        return self._part(index, "__getitem__")

    def _part(self, index, how: str):
        # item i comes from `second` when floor((i + 1) * share) steps up: the share spread evenly
        if int((index + 1) * self.share) > int(index * self.share):
            return getattr(self.second, how)(int(index * self.share) % len(self.second))
        return getattr(self.first, how)((index - int((index + 1) * self.share)) % len(self.first))
