"""`MatFusePipeline`: MaterialRequests in, MaterialMaps out.

    pipe = MatFusePipeline.from_pretrained("path/to/model", device="auto", dtype="fp32")
    maps = pipe([MaterialRequest(prompt="red bricks", seed=3)])
"""

from __future__ import annotations

import contextlib
import threading
import warnings
from itertools import groupby
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from ..imaging_libraries import cv2
from ..palette_sketch import binarize_sketch, extract_palette, extract_sketch, pad_palette
from ..maps import MAP_NAMES, MaterialMaps, unit_normals
from ..priors import IMPLIED_PALETTE_STRENGTH, apply_reading, implied_palette, read_prompt
from ..request import MaterialRequest, RequestInputs
from . import checkpoint, photo
from .backends import decoder_backend, resolve_backend, unet_backend
from .checkpoint import DEFAULT_MODEL
from .config import PRESETS
from .blending import composite
from .estimator import MapEstimator, shipped_estimator
from .devices import cpu_has_bf16, model_dtype, resolve_device, resolve_dtype, unet_parameters
from .feature_cache import CachedUNet
from .highres import DETAIL_STRENGTH, add_detail, resize_maps, structure_size
from .int8 import int8_available, quantize_linears
from .matfuse import MatFuseModel, circular_padding, store_autocast_weights
from .sampling import SCHEDULES, Conditioning, Inpainting, guided_denoiser, sample, volumetric_inpainting
from .windows import WindowedUNet

TORCH_DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16, "fp16": torch.float16,
                "int8": torch.float32}  # int8: the UNet's linear layers in int8 (model/int8.py), the rest fp32
VQ_TILE = 1024  # map pixels; larger maps are encoded and decoded in tiles (model/tiled_vq.py)


class MatFusePipeline:
    def __init__(self, model: MatFuseModel, device: str = "auto", dtype: str = "fp32", batch_size: int = 4,
                 model_id: str = "", vq_tile: int | None = VQ_TILE, backend: str = "auto",
                 feature_cache: int = 0, window: int | None = None, detail_strength: float = DETAIL_STRENGTH,
                 estimator: MapEstimator | None = None):
        self.precision = resolve_dtype(dtype, device, backend, unet_parameters(model.unet))  # fp32, bf16, fp16, int8
        self.device = resolve_device(device)
        if self.precision == "bf16" and self.device.type == "cpu" and cpu_has_bf16() is False:
            warnings.warn("bf16 on a CPU without bf16 instructions is emulated and far slower than fp32",
                          RuntimeWarning, stacklevel=2)
        if self.precision == "int8" and (self.device.type != "cpu" or not int8_available()):
            raise ValueError(f"int8 runs on torch's int8 CPU kernels, not on {self.device.type} here; use fp32")
        self.dtype = TORCH_DTYPES[self.precision]
        self.model = model.to(self.device).eval()
        store_autocast_weights(model.unet, self.dtype)  # the UNet's convolutions in the dtype they run in
        # bf16 holds the decoder's too: 2.4x faster at 512^2, its maps within 0.025 of fp32's in [-1, 1]
        # (fp16's range on a GPU decoder is not measured: it stays fp32 there).
        if self.dtype == torch.bfloat16:
            store_autocast_weights(model.vq.post_quant_conv, self.dtype)
            store_autocast_weights(model.vq.decoder, self.dtype)
        if self.precision == "int8":
            quantize_linears(model.unet)
        self.backend = resolve_backend(backend, self.device, self.dtype, model.unet)  # where the UNet runs
        self._unet = unet_backend(self.model, self.backend)
        self._decode = decoder_backend(self.model, self.backend)  # maps decoded whole; tiles stay eager
        self.feature_cache = feature_cache  # N > 1: the whole UNet every N-th step (model/feature_cache.py)
        # Latent pixels: wider latents are sampled over overlapping windows, a quarter of one
        # overlapping (model/windows.py). None: the whole latent at once (the default for now: at
        # 512^2 the shipped model's windows of 32 were 1.5x slower and showed faint seams).
        self.window = window
        if window and feature_cache > 1:  # the cached deep features would be one window's
            raise ValueError("feature caching and window diffusion cannot be combined yet")
        self.batch_size = batch_size
        self.vq_tile = vq_tile  # None: decode (and encode) every map whole
        self.detail_strength = detail_strength  # of maps above their structure pass's size (model/highres.py)
        # Photo materials above the native size: laid out at the native size, then the detail pass (True:
        # one pass at full size, which turned the real asphalt glossy at 512^2: docs/photo_materials.md).
        self.photo_full_size = False
        # Up to this scale the detail pass starts from the structure's latent upsampled, not from its
        # maps resized and encoded again: 512^2 from 256^2 gave the same figures 1.5x faster; at 1024^2
        # the shipped model's leather kept 8% less detail that way (docs/model.md). 0: always encode.
        self.latent_detail_scale = 2
        self._lock = threading.RLock()
        self._nulls: dict[int, tuple] = {}  # map size -> null image and text tokens, null sketch features
        self._text_ready = False  # warm_up loaded the text tower
        # Photo materials: their maps read from the photo by this (model/estimator.py), not sampled
        # around it; None: sampled (model/photo.py: photo_source)
        self.estimator = estimator
        self.model_id = model_id or model.config.name

    @classmethod
    def from_pretrained(cls, name_or_folder: str = "default", clip_dir=None, **kwargs) -> "MatFusePipeline":
        """A model folder, "default" (the model shipped in the package) or a preset name (random weights)."""
        if name_or_folder in PRESETS:
            return cls(MatFuseModel(PRESETS[name_or_folder](), clip_dir=clip_dir),
                       model_id=f"{name_or_folder}-random-init", **kwargs)
        folder = DEFAULT_MODEL if name_or_folder == "default" else Path(name_or_folder)
        if name_or_folder == "default" and not (folder / checkpoint.WEIGHTS_NAME).is_file():
            raise FileNotFoundError(f"no default model is shipped in {folder} yet; pass a model folder")
        kwargs["dtype"] = model_dtype(kwargs.get("dtype", "fp32"), folder, kwargs.get("device", "auto"),
                                      kwargs.get("backend", "auto"))
        model = checkpoint.from_pretrained(folder, clip_dir=clip_dir, lazy_encoders=True,  # read at a first edit
                                           dtype=TORCH_DTYPES[kwargs["dtype"]], int8=kwargs["dtype"] == "int8")
        kwargs.setdefault("estimator", shipped_estimator())
        return cls(model, model_id=str(name_or_folder), **kwargs)

    @torch.no_grad()
    def warm_up(self, text: bool = True) -> "MatFusePipeline":
        """With `text` (prompts will follow), loads the text tower (MiniLM, or CLIP) now, so that the
        first prompt's time is its own. Prompt-less requests use the model's saved empty prompt."""
        if text and not self._text_ready:
            with self._lock:
                self.model.prompts.encode_text(["a material"], device=self.device)
                self._text_ready = True
        return self

    @property
    def unet_backend(self) -> str:
        """Where the UNet runs when sampling: feature caching runs it eagerly."""
        return "eager" if self.feature_cache > 1 else self.backend

    @property
    def resolution_step(self) -> int:
        return self.model.config.vq.downsample

    def __call__(self, requests: MaterialRequest | list[MaterialRequest],
                 inputs: RequestInputs | list[RequestInputs] | None = None, *,
                 latents: torch.Tensor | list[torch.Tensor] | None = None, progress: bool = True, callback=None):
        """Maps for one request (or a list: batched through the UNet where they can be).

        `inputs`: each request's pictures (`read_inputs(request)`); needed where a request names
        files, since the pipeline reads none. `latents`: each request's starting noise,
        (C, h, w) for its structure pass, instead of the noise of its seed (a caller's own
        generator, as diffusers pipelines allow). `callback` observes every step of the structure
        pass: {"x", "i", "t", "denoised"} (latents of the batch being sampled;
        `self.model.from_latent(denoised)` decodes a live preview)."""
        single = isinstance(requests, MaterialRequest)
        requests = [requests] if single else list(requests)
        inputs = _per_request(inputs, RequestInputs, len(requests), "inputs") or [RequestInputs()] * len(requests)
        latents = _per_request(latents, torch.Tensor, len(requests), "latents") or [None] * len(requests)
        for r, given in zip(requests, inputs):
            if not given.matches(r):
                raise ValueError(f"{r.prim_path or 'request'}: its inputs must hold a picture for exactly the files "
                                 f"it names: pass read_inputs(request)")
        # One call at a time: tiling switches the model's convolutions to circular padding while it
        # samples, so two threads sharing a pipeline would each see the other's padding.
        with self._lock:
            results: list[MaterialMaps | None] = [None] * len(requests)
            for chunk in self.batches(requests):
                if self.estimates(requests[chunk[0]]):
                    made = [self._estimated(requests[i], inputs[i]) for i in chunk]
                else:
                    made = self._generate([requests[i] for i in chunk], [inputs[i] for i in chunk],
                                          [latents[i] for i in chunk], progress, callback)
                for i, maps in zip(chunk, made):
                    results[i] = maps
        return results[0] if single else results

    def batches(self, requests: list[MaterialRequest]) -> list[list[int]]:
        """How requests go through the UNet: their indices grouped by what one batch shares (sizes,
        steps, tiling, sampler), at most `batch_size` a batch. A caller that runs the batches one
        by one (`self([requests[i] for i in batch])`) gets the maps of one call, a batch at a time."""
        keys = [self._batch_key(r) for r in requests]
        order = sorted(range(len(requests)), key=keys.__getitem__)
        batches = []
        for _, group in groupby(order, key=keys.__getitem__):
            group = list(group)
            batches += [group[start:start + self.batch_size] for start in range(0, len(group), self.batch_size)]
        return batches

    def estimates(self, r: MaterialRequest) -> bool:
        """Whether the request's maps are read from its photo by the estimator, not sampled."""
        return r.is_photo and self.estimator is not None

    def _batch_key(self, r: MaterialRequest):
        return (self.estimates(r), r.resolution, self.structure_size(r), r.steps, r.tileable, r.sampler)

    def structure_size(self, r: MaterialRequest) -> int:
        """Map pixels of the pass that lays the material out: its extent at the model's native texel
        density. Edits sample at their final size, around the kept pixels; photo materials at the
        photo's size up to the native size, their kept photo put back at the final size."""
        if r.is_edit or (r.is_photo and self.photo_full_size):
            return r.resolution
        if r.is_photo:
            return min(r.resolution, self.model.config.resolution)
        return structure_size(r.resolution, r.extent, self.model.config.resolution, self.resolution_step)

    # --- one batch -----------------------------------------------------------------------
    @torch.no_grad()
    def _generate(self, batch: list[MaterialRequest], inputs: list[RequestInputs], latents: list, progress: bool,
                  callback=None) -> list[MaterialMaps]:
        model, dev = self.model, self.device
        _, final_size, size, steps, tileable, sampler = self._batch_key(batch[0])
        if final_size % self.resolution_step:
            raise ValueError(f"{batch[0].prim_path or 'request'}: resolution {final_size} is not a multiple of "
                             f"{self.resolution_step}")
        for r, given in zip(batch, inputs):
            if r.is_edit and given.edit_source.resolution != (r.resolution, r.resolution):
                raise ValueError(f"{r.prim_path or 'request'}: an edit runs at its source maps' size: they are "
                                 f"{given.edit_source.resolution}, its resolution is {r.resolution}")
        latent = size // self.resolution_step
        shape = (model.config.vq.latent_channels, latent, latent)
        noise = [torch.randn(shape, generator=torch.Generator().manual_seed(r.seed)) if given is None
                 else _checked_latent(given, shape, r) for r, given in zip(batch, latents)]
        x_t = torch.stack(noise).to(dev)
        guidance = torch.tensor([r.guidance_scale for r in batch], device=dev)

        cond, uncond = self._conditioning(batch, inputs, size)
        sources = [_source_maps(r, given, size) for r, given in zip(batch, inputs)]
        # {map: (size, size) 1 = sampled} of each kept source
        masks = [_regenerated(r, given, size) for r, given in zip(batch, inputs)]
        inpaint = self._inpainting(batch, sources, masks, latent) if any(sources) else None
        # Tiling: every padded conv of the UNet and the decoder wraps around while sampling and decoding.
        padding = circular_padding(model.unet, model.vq.decoder) if tileable else contextlib.nullcontext()
        with padding:
            with self._autocast(), torch.no_grad():
                blend = volumetric_inpainting(model, inpaint) if inpaint is not None else None
                unet = self._unet
                if self.window and latent > self.window:  # the UNet sees one window at a time
                    unet = WindowedUNet(unet, self.window, self.window // 4, wrap=tileable)
                elif self.feature_cache > 1:
                    unet = CachedUNet(model, self.feature_cache)
                denoise = guided_denoiser(model, cond, uncond, guidance, unet)
                x0 = sample(denoise, x_t, SCHEDULES[sampler](model, steps), callback, blend, progress)
            # One material at a time: a batch of 4 decoded together took 1.5x as long as 4 alone on 2 cores.
            decoded = [model.from_latent(x[None].float(), tile=self.vq_tile, decode=self._decode).clamp(-1, 1)
                       for x in x0]
        out = []
        for i, (r, given, packed, source, mask) in enumerate(zip(batch, inputs, decoded, sources, masks)):
            if final_size > size:  # detail at the final size, over the structure just made
                packed = self._add_detail(r, packed, final_size, cond.select(i), uncond.select(i),
                                          x0[i:i + 1].float() if final_size <= self.latent_detail_scale * size
                                          else None)
                if source is not None:  # a photo: its pixels are kept at the final size
                    source, mask = _source_maps(r, given, final_size), _regenerated(r, given, final_size)
            elif final_size < size:
                packed = resize_maps(packed, final_size, tileable)
            maps = _normalise_normals(MaterialMaps.from_packed(packed[0].cpu()))
            if r.reading is not None:  # the measured F0, diffuse and finish the prompt's words name
                maps = apply_reading(maps, r.reading)
            if source is not None:
                maps = composite(maps, source, mask, tileable)
            out.append(maps)
        return out

    def _estimated(self, r: MaterialRequest, given: RequestInputs) -> MaterialMaps:
        finish = read_prompt(r.prompt).roughness if r.prompt and r.priors == "on" else None
        return photo.estimated_maps(self.estimator, given.photo, r.resolution, r.tileable, finish)

    def _add_detail(self, r: MaterialRequest, coarse: torch.Tensor, size: int, cond: Conditioning,
                    uncond: Conditioning, structure: torch.Tensor | None = None) -> torch.Tensor:
        latent = size // self.resolution_step
        # The request's third noise stream (the first is the structure's, the second an edit's).
        noise = torch.randn((1, self.model.config.vq.latent_channels, latent, latent),
                            generator=torch.Generator().manual_seed(r.seed + 2))
        with self._autocast():
            return add_detail(self.model, self._unet, coarse, size, cond, uncond, r.guidance_scale, r.sampler,
                              r.steps, noise.to(self.device), r.tileable, self.detail_strength,
                              self.vq_tile, structure=structure, decode=self._decode).clamp(-1, 1)

    def _autocast(self):  # no weight cache: 0.5 GB less at the official size, at the same speed
        return contextlib.nullcontext() if self.dtype == torch.float32 else torch.autocast(
            device_type=self.device.type, dtype=self.dtype, cache_enabled=False)

    def _conditioning(self, batch: list[MaterialRequest], inputs: list[RequestInputs], size: int):
        model, dev = self.model, self.device
        n = len(batch)
        # A photo material's photo is also its image prompt: the render-like picture the model was taught to read.
        references = [given.image if given.image is not None else given.photo for given in inputs]
        images = torch.stack([_rgb_tensor(ref, size) if ref is not None else torch.zeros(3, size, size)
                              for ref in references])
        colours = model.config.conditions.palette_colours
        sketches, palettes, strengths = {}, [], []  # sketches: batch index -> (size, size), the drawn ones
        for i, (r, given, image) in enumerate(zip(batch, inputs, images)):  # (3, size, size) each
            reference = (r.image or r.photo) and r.image_mode == "full"  # it also lends its palette and structure
            if given.sketch is not None:
                sketches[i] = binarize_sketch(given.sketch, size)
            elif reference:
                sketches[i] = extract_sketch(image.permute(1, 2, 0).numpy())
            palette, strength = _palette(r, reference, image, colours)
            palettes.append(pad_palette(palette, colours))  # no colours: zeros, the absent palette
            strengths.append(strength)
        palettes = torch.from_numpy(np.stack(palettes))
        null_image, null_text, null_sketch = (null.expand(n, *null.shape[1:]) for null in self._null_tokens(size))
        sketch_features = null_sketch.clone()  # (n, 4, size / 8, size / 8); the null sketch's where none is drawn
        if sketches:
            drawn = torch.from_numpy(np.stack(list(sketches.values())))[:, None].to(dev)
            sketch_features[list(sketches)] = model.sketch_encoder(drawn).to(sketch_features.dtype)
        # An absent condition is the same encoder on its null input, as in training.
        has_image = torch.tensor([ref is not None for ref in references], device=dev)[:, None]
        # A batch without images never runs the image tower (for CLIP, a ViT-B/16 per request).
        image_tok = (torch.where(has_image, model.prompts.encode_image(images.to(dev)), null_image)
                     if has_image.any() else null_image)
        text_tok = model.prompts.encode_text([r.prompt for r in batch], device=dev)
        cond = Conditioning(model.context(image_tok, text_tok, palettes.to(dev), torch.tensor(strengths, device=dev)),
                            sketch_features)
        uncond = Conditioning(model.context(null_image, null_text, torch.zeros_like(palettes, device=dev)), null_sketch)
        return cond, uncond

    def _null_tokens(self, size: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The tokens of an absent image and prompt, (1, D) each, and the features of an absent
        sketch, (1, 4, size / 8, size / 8): the same for every request, computed once a size."""
        if size not in self._nulls:
            zeros_image = torch.zeros(1, 3, size, size, device=self.device)
            self._nulls[size] = (self.model.prompts.encode_image(zeros_image),
                                 self.model.prompts.encode_text([""], device=self.device),
                                 self.model.sketch_encoder(torch.zeros(1, 1, size, size, device=self.device)))
        return self._nulls[size]

    def _inpainting(self, batch, sources, masks, latent) -> Inpainting:
        model, dev = self.model, self.device
        c_lat = model.config.vq.latent_channels
        x0, keep = [], []
        for source, regenerated in zip(sources, masks):
            if source is None:  # a plain request in a batch with edits: regenerate everything
                x0.append(torch.zeros(c_lat, latent, latent))
                keep.append(torch.zeros(c_lat, latent, latent))
                continue
            packed = torch.from_numpy(source.to_packed())[None].to(dev)
            x0.append(model.to_latent(packed)[0].cpu())
            k = torch.ones(c_lat, latent, latent)
            for part, name in zip(model.config.vq.latent_slices, MAP_NAMES):
                if name in regenerated:  # a latent cell is regenerated if any of its pixels is
                    pixel = torch.from_numpy(regenerated[name])[None, None]
                    k[part] = 1 - F.max_pool2d(pixel, self.resolution_step)[0]
            keep.append(k)
        x0, keep = torch.stack(x0).to(dev), torch.stack(keep).to(dev)
        # One generator per request (its seed's second stream): an edit batched with others is the edit alone.
        gens = [torch.Generator().manual_seed(r.seed + 1) for r in batch]
        return Inpainting(x0, keep,
                          lambda i: torch.stack([torch.randn(x0.shape[1:], generator=g) for g in gens]).to(dev))


def _per_request(values, kind, count: int, name: str) -> list | None:
    """`values` as one per request (a single one for a single request); None when not given."""
    if values is None:
        return None
    values = [values] if isinstance(values, kind) else list(values)
    if len(values) != count:
        raise ValueError(f"{len(values)} {name} given for {count} requests")
    return values


def _checked_latent(noise: torch.Tensor, shape: tuple, r: MaterialRequest) -> torch.Tensor:
    if tuple(noise.shape) != shape:
        raise ValueError(f"{r.prim_path or 'request'}: its latents must be {shape}, not {tuple(noise.shape)}")
    return noise.float().cpu()


def _source_maps(r: MaterialRequest, given: RequestInputs, size: int) -> MaterialMaps | None:
    """The maps an edit or a photo material keeps (in part), at the sampling size; None for others."""
    if r.is_edit:
        return given.edit_source
    if r.is_photo:
        return photo.photo_source(given.photo, size, r.tileable)
    return None


def _regenerated(r: MaterialRequest, given: RequestInputs, size: int) -> dict[str, np.ndarray]:
    """{map: (size, size) float32, 1 where it is sampled} of the maps an edit or photo material
    regenerates; the maps it does not name are kept whole."""
    if r.is_photo:
        return {name: np.ones((size, size), np.float32) for name in r.regenerated_maps}
    region = _mask(given.edit_mask, size) if given.edit_mask is not None else np.ones((size, size), np.float32)
    return {name: region for name in r.regenerated_maps}


def _palette(r: MaterialRequest, reference: bool, image: torch.Tensor, colours: int) -> tuple:
    """(colours, strength) a request conditions on: the authored palette, else its image prompt's
    (full mode), else the one its words imply (priors/reading.py), as a hint (at full strength it
    overrode the material the prompt names); () when none."""
    if r.palette:
        return r.palette, 1.0
    if reference:
        return extract_palette(image.permute(1, 2, 0).numpy(), colours), 1.0
    return (implied_palette(r.reading) if r.reading is not None else ()), IMPLIED_PALETTE_STRENGTH


def _rgb_tensor(img: np.ndarray, size: int) -> torch.Tensor:
    """(H, W, 3) -> (3, size, size) in [0, 1]."""
    img = cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA) if img.shape[:2] != (size, size) else img
    return torch.from_numpy(np.clip(img, 0, 1)).permute(2, 0, 1).float()


def _mask(img: np.ndarray, size: int) -> np.ndarray:
    """White = regenerate; (size, size) float32 in {0, 1}."""
    grey = img[..., :3].mean(axis=2) if img.shape[2] >= 3 else img[..., 0]
    if grey.shape != (size, size):
        grey = cv2.resize(grey, (size, size), interpolation=cv2.INTER_NEAREST)
    return (grey > 0.5).astype(np.float32)


def _normalise_normals(maps: MaterialMaps) -> MaterialMaps:
    return maps.replace(normal=unit_normals(maps.normal))
