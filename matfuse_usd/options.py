"""`JobOptions`: what a job generates, how, and what it delivers, for `generate`, `batch` and the
hooks alike.

The command line is made from these fields (parser.py: one flag per field, its help and check
below; the delivery's and the thumbnail's flags are delivery/arguments.py's and --no-thumbnail),
so the Python API and the CLI take the same settings by the same names:

    generate_scene(scene, out, JobOptions(steps=20, delivery=Delivery(mtlx=True)))
    # matfuse-usd generate SCENE --out OUT --steps 20 --mtlx
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from . import checks
from .delivery import Delivery
from .errors import ArgumentError
from .limits import (DEFAULT_MAX_IMAGE_PIXELS, DEFAULT_MAX_RESOLUTION, MAX_EXTENT, MAX_GUIDANCE, MAX_SEED, MAX_STEPS,
                     PRIORS, SAMPLERS)

if TYPE_CHECKING:
    from .request import MaterialRequest


def option(default, help: str, **argument):
    """A field with its command-line flag's help; `parse` (a check from checks.py), `choices` and
    `metavar` go to argparse. The flag is the field's name: --max-resolution for max_resolution."""
    return field(default=default, metadata={"help": help, **argument})


@dataclass(frozen=True, kw_only=True)
class JobOptions:
    """What and how a job generates and what it delivers: the same fields for `generate`, `batch`
    and the hooks, and the flags of `generate` and `batch`.

    The generation fields win over the prim's attribute when given (None: the prim's value)."""
    model: str | None = option(None, "'default' (shipped), a model folder, or a converted official folder "
                                     "(wins over matfuse:model)", parse=checks.model_folder)
    steps: int | None = option(None, "sampling steps (wins over matfuse:steps)",
                               parse=checks.whole_number(1, MAX_STEPS))
    sampler: str | None = option(None, "ddim (the paper's), dpmpp-2m or unipc (wins over matfuse:sampler)",
                                 choices=SAMPLERS)
    guidance: float | None = option(None, "guidance scale (wins over matfuse:guidanceScale)",
                                    parse=checks.real_number(0, MAX_GUIDANCE))
    seed: int | None = option(None, "seed 0..2^32-1 (wins over matfuse:seed)", parse=checks.whole_number(0, MAX_SEED))
    resolution: int | None = option(None, "map size in pixels, a multiple of 8 (wins over matfuse:resolution; "
                                          "not for edits)", parse=checks.whole_number(8, None, 8), metavar="PX")
    extent: float | None = option(None, "surface covered, in model tiles across a side: 1 = the 256 px preview's "
                                        "material at any --resolution (wins over matfuse:extent; not for edits)",
                                  parse=checks.real_number(0, MAX_EXTENT, open_low=True))
    priors: str | None = option(None, "on: the prompt's material, colour and finish words steer the maps with "
                                      "measured values; off: the model alone (wins over matfuse:priors)",
                                choices=PRIORS)
    device: str = option("auto", "auto, cpu, cuda, cuda:N or mps", parse=checks.device)
    dtype: str = option("auto", "the model's number format: auto (default) is bf16 on CPUs where a probe finds it "
                                "fast (unless --backend onnx), else int8 for a large model (the official one) on "
                                "the CPU, else fp32; fp16 for GPUs; int8: the UNet's linear layers in int8 (CPU)",
                        choices=("auto", "fp32", "bf16", "fp16", "int8"))
    backend: str = option("auto", "where the UNet runs: onnx (ONNX Runtime, CPU fp32), eager (PyTorch), auto "
                                  "(default: onnx where it can run fp32, eager for bf16)", choices=("auto", "eager", "onnx"))
    threads: int | None = option(None, "CPU threads the model uses (default: torch's, one per core); farm tasks "
                                       "sharing a node: each its share of the cores",
                                 parse=checks.whole_number(1, 1024), metavar="N")
    feature_cache: int = option(0, "N > 1: run the whole UNet every N-th step only, the shallow layers in between "
                                   "(DeepCache; faster, slightly different; runs the UNet eagerly)",
                                parse=checks.whole_number(0, 100), metavar="N")
    clip_dir: str | None = option(None, "OpenAI CLIP ViT-B/16 saved with transformers' save_pretrained: the "
                                        "official model's text and image encoder (default: $MATFUSE_CLIP_DIR)",
                                  parse=checks.clip_folder, metavar="FOLDER")
    max_resolution: int = option(DEFAULT_MAX_RESOLUTION, f"resolution cap, also after --resolution (default "
                                                         f"{DEFAULT_MAX_RESOLUTION})",
                                 parse=checks.whole_number(8, None, 8))
    max_image_pixels: int = option(DEFAULT_MAX_IMAGE_PIXELS, "largest sketch, image or mask in pixels (default "
                                                             "8192^2)", parse=checks.whole_number(1))
    # How the maps are written and what comes beside the USD; a dict of Delivery's fields is taken
    # too, as pipeline settings come: {"workflow": "metallic", "mtlx": True}.
    delivery: Delivery = field(default_factory=Delivery)
    thumbnail: bool = True  # the output's thumbnail, rendered and registered on its default prim
    thumbnail_size: int = 256  # pixels a side, 16..4096

    def __post_init__(self):
        if isinstance(self.delivery, dict):
            try:
                object.__setattr__(self, "delivery", Delivery(**self.delivery))
            except TypeError as err:  # a key Delivery does not have
                raise ArgumentError(f"JobOptions: `delivery`: {err}") from None
        if not isinstance(self.delivery, Delivery):
            raise ArgumentError(f"JobOptions: `delivery` must be a Delivery or a dict of its fields, "
                                f"not {type(self.delivery).__name__}")
        if type(self.thumbnail_size) is not int or not 16 <= self.thumbnail_size <= 4096:
            raise ArgumentError(f"JobOptions: `thumbnail_size` must be a whole number in 16..4096, "
                                f"not {self.thumbnail_size!r}")

    def apply(self, request: MaterialRequest) -> MaterialRequest:
        changes = {"model": self.model, "steps": self.steps, "guidance_scale": self.guidance, "seed": self.seed,
                   "sampler": self.sampler, "resolution": self.resolution, "extent": self.extent, "priors": self.priors}
        if request.is_edit:  # an edit keeps its source maps' size and density
            changes.update(resolution=None, extent=None)
        return dataclasses.replace(request, **{k: v for k, v in changes.items() if v is not None})

    def pipeline_key(self, model: str) -> tuple:
        """What a loaded pipeline is specific to: one pool entry for each."""
        return model, self.device, self.dtype, self.backend, self.feature_cache, self.clip_dir
