"""`MaterialRequest`: what to generate, validated, independent of USD."""

from __future__ import annotations

import hashlib
import importlib.util
import json
import math
import numbers
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .errors import RequestError, printable
from .limits import (DEFAULT_MAX_RESOLUTION, DEFAULT_SAMPLER, DEFAULT_STEPS, IMAGE_MODES, MAX_EXTENT, MAX_GUIDANCE, MAX_PALETTE_COLOURS, MAX_SEED, MAX_STEPS,
                     PHOTO_FITS, PHOTO_GENERATED, PRIORS, SAMPLERS)
from .maps import MAP_NAMES, MaterialMaps
from .priors import PRIORS_VERSION, PromptReading, read_prompt
from .textures import file_digest, read_colour_image, read_image, read_maps


__all__ = ["MaterialRequest", "RequestInputs", "read_inputs", "RequestError", "MAX_PALETTE_COLOURS", "DEFAULT_MAX_RESOLUTION", "MAX_EXTENT", "MAX_SEED",
           "SAMPLERS"]


@dataclass(frozen=True)
class MaterialRequest:
    """One material to generate, or to edit.

    Paths are absolute files on disk. `palette` colours are sRGB-encoded in [0, 1], as the
    model sees them. `edit_maps` names the maps to regenerate from `edit_source_maps`;
    `edit_mask` restricts regeneration to its white pixels.

    `photo` is kept as the diffuse (albedo) map, exactly (resampled only to `resolution`), and the
    other three maps are generated around it by volumetric inpainting (the paper's map-level
    editing); with `tileable` the photo is first made seamless with its own pixels (model/quilting.py).
    A photo that is not square is made so by `photo_fit`: "crop" its centre square, "mirror" it out
    to a square of its long side. `image_mode` "full" conditions an image prompt on the image's embedding and
    also on its own palette and structure (sketch), unless the request gives its own; "embedding"
    on the embedding alone, as the paper does.

    `resolution` is the maps' size in pixels; `extent` how much surface they cover, in model tiles
    (the model's native size, 256 px for the shipped one) across a side: extent 1 at 2048 px is the
    material of 256 px at eight times the texel density; extent 8 at 2048 px is eight tiles' worth
    at the native density. Edits keep the source maps' size and density (extent is not used).

    `priors` "on": what the prompt's words say of the material (`reading`: measured albedo, F0 and
    finish, matfuse_usd/priors) steers a generated material; an authored palette wins over the
    implied one. Photos and edits keep their pixels and are not steered.
    """

    prompt: str = ""
    palette: tuple[tuple[float, float, float], ...] = ()
    sketch: str | None = None
    image: str | None = None
    image_mode: str = "full"
    photo: str | None = None
    photo_fit: str = "crop"
    seed: int = 0
    resolution: int = 256
    extent: float = 1.0
    steps: int = DEFAULT_STEPS
    guidance_scale: float = 5.0
    sampler: str = DEFAULT_SAMPLER
    tileable: bool = True
    priors: str = "on"
    model: str = "default"
    edit_maps: tuple[str, ...] = ()
    edit_mask: str | None = None
    edit_source_maps: dict[str, str] = field(default_factory=dict)
    # Where the request came from (USD side); not part of what is generated.
    prim_path: str = field(default="", compare=False)
    target: str = field(default="geometry", compare=False)  # "geometry" (bind) or "material" (fill)
    edit_source: str = field(default="", compare=False)

    def __post_init__(self):
        self.validate()

    def validate(self, max_resolution: int | None = None) -> None:
        """Raises RequestError; `max_resolution` is the caller's cap (None: no cap)."""
        def fail(attribute, message):
            raise RequestError(message, prim=self.prim_path, attribute=attribute)

        if not isinstance(self.prompt, str):
            fail("matfuse:prompt", f"expected text, got {type(self.prompt).__name__}")
        if not _is_sequence(self.palette) or not all(_is_sequence(c) for c in self.palette):
            fail("matfuse:palette", f"expected a list of (r, g, b) colours, got {printable(repr(self.palette))[:80]}")
        if len(self.palette) > MAX_PALETTE_COLOURS:
            fail("matfuse:palette", f"{len(self.palette)} colours given, at most {MAX_PALETTE_COLOURS}")
        for colour in self.palette:
            if len(colour) != 3 or not all(_is_real(c) and 0.0 <= c <= 1.0 for c in colour):
                fail("matfuse:palette", f"colour {tuple(colour)} is outside [0, 1]")
        for attribute, value in (("matfuse:seed", self.seed), ("matfuse:resolution", self.resolution),
                                 ("matfuse:steps", self.steps)):
            if not _is_int(value):
                fail(attribute, f"expected a whole number, got {value!r}")
        if not 0 <= self.seed <= MAX_SEED:
            fail("matfuse:seed", f"{self.seed} is outside 0..{MAX_SEED}")
        if self.resolution <= 0 or self.resolution % 8:
            fail("matfuse:resolution", f"{self.resolution} is not a positive multiple of 8")
        if max_resolution is not None and self.resolution > max_resolution:
            fail("matfuse:resolution", f"{self.resolution} is above the cap of {max_resolution}")
        if not _is_real(self.extent) or not 0 < self.extent <= MAX_EXTENT:
            fail("matfuse:extent", f"{self.extent} is not above 0 and at most {MAX_EXTENT:g}")
        if not 1 <= self.steps <= MAX_STEPS:
            fail("matfuse:steps", f"{self.steps} is not between 1 and {MAX_STEPS}")
        if not _is_real(self.guidance_scale) or not 0 <= self.guidance_scale <= MAX_GUIDANCE:
            fail("matfuse:guidanceScale", f"{self.guidance_scale} is not between 0 and {MAX_GUIDANCE:g}")
        if self.image_mode not in IMAGE_MODES:
            fail("matfuse:image:mode", f"unknown mode {self.image_mode!r} (expected {', '.join(IMAGE_MODES)})")
        if self.priors not in PRIORS:
            fail("matfuse:priors", f"unknown value {printable(repr(self.priors))[:40]} (expected {' or '.join(PRIORS)})")
        if self.photo_fit not in PHOTO_FITS:
            fail("matfuse:photo:fit", f"unknown value {printable(repr(self.photo_fit))[:40]} "
                                      f"(expected {' or '.join(PHOTO_FITS)})")
        if self.photo is not None and self.edit_maps:
            fail("matfuse:photo", "a photo material cannot also edit another material (matfuse:edit:maps)")
        if self.sampler not in SAMPLERS:
            fail("matfuse:sampler", f"unknown sampler {self.sampler!r} (expected {', '.join(SAMPLERS)})")
        if self.sampler == "unipc" and importlib.util.find_spec("diffusers") is None:
            fail("matfuse:sampler", "unipc runs on diffusers, which is not installed (pip install "
                                    "'matfuse-usd[official]'); ddim and dpmpp-2m need nothing more")
        if self.sampler == "ddim" and self.steps >= MAX_STEPS:  # its spacing's +1 needs one timestep spare
            fail("matfuse:steps", f"{self.steps}: DDIM runs at most {MAX_STEPS - 1} steps")
        if not _is_sequence(self.edit_maps):
            fail("matfuse:edit:maps", f"expected a list of map names, got {type(self.edit_maps).__name__}")
        unknown = [m for m in self.edit_maps if m not in MAP_NAMES]
        if unknown:
            fail("matfuse:edit:maps", f"unknown map {unknown[0]!r} (expected {', '.join(MAP_NAMES)})")
        if self.edit_maps:
            kept = [m for m in MAP_NAMES if m not in self.edit_source_maps]
            if kept:
                fail("matfuse:edit:source", f"the source material has no {kept[0]} texture to edit")
        for attribute, path in (("matfuse:sketch", self.sketch), ("matfuse:image", self.image),
                                ("matfuse:photo", self.photo), ("matfuse:edit:mask", self.edit_mask)):
            if path is not None and not isinstance(path, (str, os.PathLike)):
                fail(attribute, f"expected a file path, got {type(path).__name__}")
            if path is not None and not Path(path).is_file():
                fail(attribute, f"file not found: {printable(path)}")

    @property
    def is_edit(self) -> bool:
        return bool(self.edit_maps)

    @property
    def is_photo(self) -> bool:
        return self.photo is not None

    @property
    def reading(self) -> PromptReading | None:
        """What the prompt says of the material, where it steers the maps: priors on, not a photo or an edit."""
        if self.priors != "on" or self.is_edit or self.is_photo:
            return None
        return read_prompt(self.prompt)

    @property
    def regenerated_maps(self) -> tuple[str, ...]:
        """The maps sampled around kept ones: an edit's, or a photo material's three."""
        return PHOTO_GENERATED if self.is_photo else self.edit_maps

    def content_hash(self) -> str:
        """sha256 over what determines the generated maps: the conditions, the files' bytes, the options."""
        fields = asdict(self)
        for name in ("prim_path", "target", "edit_source"):
            fields.pop(name)
        for name in ("sketch", "image", "photo", "edit_mask"):
            if fields[name]:
                fields[name] = file_digest(fields[name])
        fields["edit_source_maps"] = {k: file_digest(v) for k, v in sorted(self.edit_source_maps.items())}
        if self.priors == "on":  # the tables and rules the words are read with
            fields["priors"] = f"on/{PRIORS_VERSION}"
        blob = json.dumps(fields, sort_keys=True, separators=(",", ":")).encode()
        return hashlib.sha256(blob).hexdigest()


@dataclass(frozen=True)
class RequestInputs:
    """The pixels of the files a request names, read once (`read_inputs`); None where it names none.

    sketch, edit_mask: (H, W, C) float32 as the file stores them. image, photo: (H, W, 3)
    sRGB-encoded float32 in [0, 1]. edit_source: the source material's maps."""
    sketch: np.ndarray | None = None
    image: np.ndarray | None = None
    photo: np.ndarray | None = None
    edit_mask: np.ndarray | None = None
    edit_source: MaterialMaps | None = None

    def matches(self, request: MaterialRequest) -> bool:
        """Whether these hold a picture for exactly the files `request` names."""
        named = (request.sketch, request.image, request.photo, request.edit_mask, request.is_edit or None)
        held = (self.sketch, self.image, self.photo, self.edit_mask, self.edit_source)
        return all((n is None) == (h is None) for n, h in zip(named, held))


def read_inputs(request: MaterialRequest) -> RequestInputs:
    """Every file `request` names, read into the arrays the pipeline takes."""
    return RequestInputs(
        sketch=read_image(request.sketch) if request.sketch else None,
        image=read_colour_image(request.image) if request.image else None,
        photo=square_photo(read_colour_image(request.photo), request.photo_fit) if request.photo else None,
        edit_mask=read_image(request.edit_mask) if request.edit_mask else None,
        edit_source=read_maps(request.edit_source_maps) if request.is_edit else None)


def square_photo(photo: np.ndarray, fit: str) -> np.ndarray:
    """(H, W, C) -> the square a photo material is made from: its centre square ("crop"), or the
    photo mirrored out on both sides of its short axis to its long side ("mirror")."""
    h, w = photo.shape[:2]
    if h == w:
        return photo
    if fit == "crop":
        side = min(h, w)
        top, left = (h - side) // 2, (w - side) // 2
        return np.ascontiguousarray(photo[top:top + side, left:left + side])
    pad = abs(h - w)
    before, after = pad // 2, pad - pad // 2
    widths = ((before, after), (0, 0)) if h < w else ((0, 0), (before, after))
    return np.pad(photo, widths + ((0, 0),) * (photo.ndim - 2), mode="symmetric")


def _is_sequence(value) -> bool:
    """A list, tuple or array (not text, bytes or a mapping, which have a length too)."""
    return hasattr(value, "__len__") and hasattr(value, "__getitem__") and not isinstance(value, (str, bytes, dict))


def _is_int(value) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _is_real(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)
