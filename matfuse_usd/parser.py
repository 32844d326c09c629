"""The command line's flags: `build_parser` and the value types that check each flag before any work."""

from __future__ import annotations

import argparse
import math
import re
from pathlib import Path

from .delivery.arguments import add_delivery_arguments
from .request import (DEFAULT_MAX_IMAGE_PIXELS, DEFAULT_MAX_RESOLUTION, MAX_EXTENT, MAX_GUIDANCE, MAX_SEED, MAX_STEPS,
                      SAMPLERS)

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2
DESCRIPTION = ("matfuse-usd: generated PBR materials for USD scenes (MatFuse). Exit 0 ok, 1 some request failed, "
               "2 usage error.")


class _Parser(argparse.ArgumentParser):
    """Usage errors as one line (the full usage is one --help away), exit 2."""

    def error(self, message: str):
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="matfuse-usd", description=DESCRIPTION)
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    _add_scene_commands(commands)
    _add_picture_commands(commands)
    _add_model_commands(commands)
    return parser


def _add_scene_commands(commands) -> None:
    """requests, import-maps, generate, batch, batch-report: reading and generating."""
    p = commands.add_parser("requests", help="list the material requests of a scene and their errors",
                            description="List the material requests of a scene, one line each, and every problem "
                                        "(file, prim, attribute); exit 1 when any request is invalid.")
    p.add_argument("scene", help="the USD scene to read")
    p.add_argument("--max-resolution", type=_int_in(8, None, 8), default=DEFAULT_MAX_RESOLUTION,
                   help=f"resolution cap (default {DEFAULT_MAX_RESOLUTION})")
    p.add_argument("--max-image-pixels", type=_int_in(1), default=DEFAULT_MAX_IMAGE_PIXELS,
                   help=f"largest sketch, image or mask in pixels (default {DEFAULT_MAX_IMAGE_PIXELS} = 8192^2)")

    p = commands.add_parser("import-maps", help="bind a material made from a folder of maps",
                            description="Bind a material made from a folder of maps (diffuse, normal, roughness, "
                                        "specular) to a prim, into an output folder; maps the folder lacks are "
                                        "generated around the ones it has.")
    p.add_argument("maps_dir", metavar="MAPS_DIR",
                   help="folder with diffuse.*, normal.*, roughness.*, specular.*")
    p.add_argument("--scene", required=True, help="source scene (never written)")
    p.add_argument("--prim", required=True, help="prim to bind (or Material to fill)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--format", choices=("png8", "png16", "exr"), default="png8", help="texture format")
    p.add_argument("--clamp", action="store_true", help="clamp textures instead of repeating them")
    p.add_argument("--no-generate", action="store_true",
                   help="refuse a folder that lacks a map, instead of generating the missing maps around the others")
    p.add_argument("--model", type=_model, help="model that generates missing maps ('default': the shipped one)")
    p.add_argument("--seed", type=_int_in(0, MAX_SEED), default=0, help="seed of the generated maps")
    p.add_argument("--steps", type=_int_in(1, MAX_STEPS), help="sampling steps of the generated maps")
    p.add_argument("--device", type=_device, default="auto", help="auto, cpu, cuda, cuda:N or mps (generating)")

    p = commands.add_parser("generate", help="generate every requested material of a scene",
                            description="Generate every material the scene requests into an output folder: a root "
                                        "layer over the source (never written), a materials layer, textures and a "
                                        "thumbnail. Flags win over the prims' attributes.")
    p.add_argument("scene", help="the source scene (never written)")
    p.add_argument("--out", required=True, help="output folder")
    _add_generation(p, thumbnail_size=512)
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    add_delivery_arguments(p)

    p = commands.add_parser("batch", help="generate materials for many scenes (folders searched recursively)",
                            description="Generate the materials of many scenes (folders searched recursively), one "
                                        "output folder each below OUT; a cache keeps every map made, so nothing is "
                                        "generated twice and an interrupted run picks up where it stopped.")
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="scene files and folders")
    p.add_argument("--out", required=True, help="output root; each scene's folder mirrors its relative path")
    p.add_argument("--jobs", type=_int_in(1, 256), default=1,
                   help="scenes in parallel processes (model loaded once each)")
    p.add_argument("--shard", type=_shard, default=(0, 1), help="I/N: this task's share of the scenes")
    p.add_argument("--report", help="write a JSON report here")
    p.add_argument("--force", action="store_true", help="regenerate even what is cached or up to date")
    p.add_argument("--usdz", action="store_true", help="also package each output as .usdz")
    _add_generation(p, thumbnail_size=256)
    add_delivery_arguments(p)

    p = commands.add_parser("batch-report", help="merge the reports of a farm job's batch shards",
                            description="Merge the JSON reports of `batch --report` (one per shard) into one, "
                                        "one line per scene; exit 1 when any scene failed or a report is missing.")
    actions = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    merge = actions.add_parser("merge", help="merge shard reports into one",
                                description="Merge the shards' reports into one; exit 1 when any scene failed or a "
                                            "report is missing.")
    merge.add_argument("reports", nargs="+", metavar="REPORT", help="the shards' report files")
    merge.add_argument("--out", required=True, help="the merged report to write (JSON)")


def _add_picture_commands(commands) -> None:
    """thumbnail, preview, export: pictures and libraries of outputs."""
    p = commands.add_parser("thumbnail", help="render a scene thumbnail (registered when SCENE is an output)",
                            description="Render a scene (pyrender over OSMesa), or a turntable of it; the picture is "
                                        "registered (UsdMedia.AssetPreviewsAPI) when SCENE is an output of generate.")
    p.add_argument("scene", help="the scene to picture")
    p.add_argument("--out", required=True, help="image file to write (.png)")
    p.add_argument("--size", type=_int_in(16, 4096), default=512, help="square size in pixels (16..4096)")
    p.add_argument("--camera", help="camera prim path (default: automatic three-quarter view)")
    p.add_argument("--exposure", type=_real_in(-64, 64), metavar="EV",
                   help="exposure in EV applied to the lights as authored (default: metered, the median lit "
                        "foreground luminance to mid-grey, plus the camera's authored exposure)")
    p.add_argument("--turntable", type=_int_in(1, 360), metavar="N",
                   help="N views around the scene at one exposure: a GIF when --out ends in .gif, else a strip")

    p = commands.add_parser("preview", help="contact sheet of the generated materials (maps, tile, sphere)",
                            description="Draw a contact sheet of an output's generated materials (or a material "
                                        "folder): per material its maps, a flat render and a sphere.")
    p.add_argument("source", metavar="SCENE_OR_MATERIAL_FOLDER", help="an output scene, or a folder of maps")
    p.add_argument("--out", required=True, help="image file to write (.png)")
    p.add_argument("--per-page", type=_int_in(1, 1000), metavar="N",
                   help="at most N materials a sheet: OUT_001.png, OUT_002.png, ... (default: one sheet)")

    p = commands.add_parser("export", help="each generated material as a self-contained library folder",
                            description="Export each generated material of an output (or a material folder) as a "
                                        "self-contained library folder: maps in both normal conventions, .mtlx, "
                                        ".glb, a preview and material.json.")
    p.add_argument("source", metavar="OUTPUT_SCENE_OR_MATERIAL_FOLDER",
                   help="an output scene of generate or batch, or a folder of maps")
    p.add_argument("--to", required=True, metavar="FOLDER", help="library folder; one subfolder per material")


def _add_model_commands(commands) -> None:
    """eval, convert-checkpoint, train: models."""
    p = commands.add_parser("eval", help="evaluate a model on held-out procedural materials",
                            description="Evaluate a model: VQ round trip, palette, sketch and text control on held-out "
                                        "procedural materials, and optionally on a folder of real ones; prints JSON.")
    p.add_argument("--model", default="default", help="'default' or a model folder")
    p.add_argument("--out", help="write the report as JSON here")
    p.add_argument("--vq-samples", type=int, default=32, help="held-out materials for the VQ round trip")
    p.add_argument("--samples", type=int, default=12, help="generated samples per conditional test")
    p.add_argument("--steps", type=_int_in(1, MAX_STEPS), default=25, help="sampling steps for the generated samples")
    p.add_argument("--sampler", choices=SAMPLERS, default="ddim", help="sampler of the generated samples (default ddim, the paper's)")
    p.add_argument("--device", type=_device, default="auto", help="auto, cpu, cuda, cuda:N or mps")
    p.add_argument("--real", metavar="FOLDER",
                   help="also evaluate a folder of real materials (official layout: one folder per material)")
    p.add_argument("--real-only", action="store_true", help="with --real: skip the procedural figures")
    _add_backend(p)

    p = commands.add_parser("convert-checkpoint", help="convert an official MatFuse checkpoint to a model folder",
                            description="Convert an official MatFuse Lightning checkpoint into a model folder "
                                        "(config.json + model.safetensors); no pickled code is run.")
    p.add_argument("ckpt", metavar="CKPT", help="official Lightning .ckpt (read without running pickled code)")
    p.add_argument("--config", help="the official model config (YAML or JSON); default: the official preset")
    p.add_argument("--out", required=True, help="model folder to write (config.json + model.safetensors)")
    p.add_argument("--raw-weights", action="store_true", help="use the raw UNet weights, not the EMA ones")
    _add_train_parser(commands)


def _add_generation(parser, thumbnail_size: int) -> None:
    """The flags of JobOptions (generate and batch take the same) and of the thumbnail."""
    parser.add_argument("--model", type=_model,
                        help="'default' (shipped), a model folder, or a converted official folder (wins over matfuse:model)")
    parser.add_argument("--steps", type=_int_in(1, MAX_STEPS), help="sampling steps (wins over matfuse:steps)")
    parser.add_argument("--sampler", choices=SAMPLERS, help="ddim (the paper's), dpmpp-2m or unipc (wins over "
                                                            "matfuse:sampler)")
    parser.add_argument("--guidance", type=_real_in(0, MAX_GUIDANCE),
                        help="guidance scale (wins over matfuse:guidanceScale)")
    parser.add_argument("--seed", type=_int_in(0, MAX_SEED), help="seed 0..2^32-1 (wins over matfuse:seed)")
    _add_size(parser)
    parser.add_argument("--device", type=_device, default="auto", help="auto, cpu, cuda, cuda:N or mps")
    parser.add_argument("--dtype", choices=("fp32", "bf16", "fp16"), default="fp32",
                        help="the model's number format (bf16 on CPUs with bf16 instructions, fp16 on GPUs)")
    _add_backend(parser)
    parser.add_argument("--clip-dir", metavar="FOLDER", type=_clip_dir,
                        help="OpenAI CLIP ViT-B/16 saved with transformers' save_pretrained: the official model's "
                             "text and image encoder (default: $MATFUSE_CLIP_DIR)")
    parser.add_argument("--max-resolution", type=_int_in(8, None, 8), default=DEFAULT_MAX_RESOLUTION,
                        help=f"resolution cap, also after --resolution (default {DEFAULT_MAX_RESOLUTION})")
    parser.add_argument("--max-image-pixels", type=_int_in(1), default=DEFAULT_MAX_IMAGE_PIXELS,
                        help="largest sketch, image or mask in pixels (default 8192^2)")
    parser.add_argument("--no-thumbnail", action="store_true", help="skip the scene thumbnail")
    parser.add_argument("--thumbnail-size", type=_int_in(16, 4096), default=thumbnail_size,
                        help=f"thumbnail size in pixels (default {thumbnail_size})")


def _add_backend(parser) -> None:
    parser.add_argument("--backend", choices=("auto", "eager", "onnx"), default="auto",
                        help="where the UNet runs: onnx (ONNX Runtime, CPU fp32), eager (PyTorch), "
                             "auto (onnx where it can, default)")
    parser.add_argument("--feature-cache", type=_int_in(0, 100), default=0, metavar="N",
                        help="N > 1: run the whole UNet every N-th step only, the shallow layers in between "
                             "(DeepCache; faster, slightly different; runs the UNet eagerly)")


def _add_size(parser) -> None:
    parser.add_argument("--resolution", type=_int_in(8, None, 8), metavar="PX",
                        help="map size in pixels, a multiple of 8 (wins over matfuse:resolution; not for edits)")
    parser.add_argument("--extent", type=_real_in(0, MAX_EXTENT, open_low=True),
                        help="surface covered, in model tiles across a side: 1 = the 256 px preview's material "
                             "at any --resolution (wins over matfuse:extent; not for edits)")


def _int_in(lo: int, hi: int | None = None, multiple: int = 1):
    """An argparse type: a whole number in lo..hi (and a multiple of `multiple`)."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if value < lo or (hi is not None and value > hi) or value % multiple:
            bound = f"{lo}..{hi}" if hi is not None else f">= {lo}"
            raise argparse.ArgumentTypeError(f"{value} is not {bound}" + (f" and a multiple of {multiple}"
                                                                           if multiple > 1 else ""))
        return value
    return parse


def _real_in(lo: float, hi: float, open_low: bool = False):
    """An argparse type: a finite number in lo..hi (above lo when `open_low`)."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not math.isfinite(value) or not lo <= value <= hi or (open_low and value == lo):
            span = f"above {lo:g} and at most {hi:g}" if open_low else f"in {lo:g}..{hi:g}"
            raise argparse.ArgumentTypeError(f"{text} is not a finite number {span}")
        return value
    return parse


def _device(text: str) -> str:
    if re.fullmatch(r"auto|cpu|mps|cuda(:\d+)?", text):
        return text
    raise argparse.ArgumentTypeError(f"{text!r} is not a device: auto, cpu, cuda, cuda:N or mps")


def _model(text: str) -> str:
    """'default' or a model folder (checked now, before any work); presets are random weights."""
    if text == "default":
        return text
    folder = Path(text).expanduser()
    if not (folder / "config.json").is_file():
        raise argparse.ArgumentTypeError(f"{text}: not a model folder ('default', or a folder with config.json "
                                         "and model.safetensors)")
    return str(folder)


def _clip_dir(text: str) -> str:
    folder = Path(text).expanduser()
    if not (folder / "config.json").is_file():
        raise argparse.ArgumentTypeError(f"{text}: not a saved CLIP folder (no config.json)")
    return str(folder)


def _shard(text: str) -> tuple[int, int]:
    index, _, count = text.partition("/")
    try:
        i, n = int(index), int(count)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--shard must be I/N, got {text!r}") from None
    if n < 1 or not 0 <= i < n:
        raise argparse.ArgumentTypeError(f"--shard {text}: need 0 <= I < N")
    return i, n


def _add_train_parser(commands) -> None:
    from .lab.train.config import LDMTrainConfig, VQTrainConfig, add_arguments
    p = commands.add_parser("train", help="train the VQ-GAN or the diffusion model (torchrun-ready)",
                            description="Train a model folder: the VQ-GAN first, then the diffusion UNet on its latents. "
                                        "Runs under torchrun on several GPUs; resumes from OUT/state.pt.")
    stages = p.add_subparsers(dest="stage", required=True, metavar="STAGE")
    for stage, text, config in (("vq", "the multi-encoder VQ-GAN", VQTrainConfig),
                                ("ldm", "the conditioned latent diffusion UNet", LDMTrainConfig)):
        add_arguments(stages.add_parser(stage, help=f"train {text}; resumes from OUT/state.pt",
                                         description=f"Train {text}; resumes from OUT/state.pt."), config)
