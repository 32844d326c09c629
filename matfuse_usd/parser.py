"""The command line's flags: `build_parser` and the value types that check each flag before any work."""

from __future__ import annotations

import argparse
from dataclasses import fields

from . import checks
from .version import __version__
from .delivery.arguments import add_delivery_arguments, delivery_from_arguments
from .options import JobOptions
from .limits import DEFAULT_MAX_IMAGE_PIXELS, DEFAULT_MAX_RESOLUTION, MAX_SEED, MAX_STEPS

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2
DESCRIPTION = ("matfuse-usd: generated PBR materials for USD scenes (MatFuse). Exit 0 ok, 1 some request failed, "
               "2 usage error.")


class OneLineParser(argparse.ArgumentParser):
    """Usage errors as one line (the full usage is one --help away), exit 2."""

    def error(self, message: str):
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="matfuse-usd", description=DESCRIPTION)
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    parser.add_argument("--version", action="version", version=f"matfuse-usd {__version__}")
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
    p.add_argument("--max-image-pixels", type=_int_in(1), default=DEFAULT_MAX_IMAGE_PIXELS,
                   help=f"largest map in pixels (default {DEFAULT_MAX_IMAGE_PIXELS} = 8192^2)")
    p.add_argument("--device", type=_device, default="auto", help="auto, cpu, cuda, cuda:N or mps (generating)")

    p = commands.add_parser("generate", help="generate every requested material of a scene",
                            description="Generate every material the scene requests into an output folder: a root "
                                        "layer over the source (never written), a materials layer, textures and a "
                                        "thumbnail. Flags win over the prims' attributes.")
    p.add_argument("scene", help="the source scene (never written)")
    p.add_argument("--out", required=True, help="output folder")
    _add_generation(p, thumbnail_size=512)
    p.add_argument("--quiet", action="store_true", help="no progress: no bars, no line per request made (stderr)")
    add_delivery_arguments(p)

    p = commands.add_parser("batch", help="generate materials for many scenes (folders searched recursively)",
                            description="Generate the materials of many scenes (folders searched recursively), one "
                                        "output folder each below OUT; a cache keeps every map made, so nothing is "
                                        "generated twice and an interrupted run picks up where it stopped.")
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="scene files and folders")
    p.add_argument("--out", required=True, help="output root; each scene's folder mirrors its relative path")
    p.add_argument("--jobs", type=_int_in(1, 256), default=1,
                   help="scenes in parallel processes (model loaded once each)")
    p.add_argument("--shard", type=_shard, default=(0, 1), help="I/N: task I's share of the scenes, I counting from 0 (0/4 to 3/4 for 4 tasks)")
    p.add_argument("--report", help="write a JSON report here")
    p.add_argument("--force", action="store_true", help="regenerate even what is cached or up to date")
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
    p.add_argument("--max-image-pixels", type=_int_in(1), default=DEFAULT_MAX_IMAGE_PIXELS,
                   help=f"largest map of a maps folder in pixels (default {DEFAULT_MAX_IMAGE_PIXELS} = 8192^2)")


def _add_model_commands(commands) -> None:
    """convert-checkpoint: models (training and evaluation are the lab's: `python -m matfuse_lab`)."""
    p = commands.add_parser("convert-checkpoint", help="convert an official MatFuse checkpoint to a model folder",
                            description="Convert an official MatFuse Lightning checkpoint into a model folder "
                                        "(config.json + model.safetensors); no pickled code is run.")
    p.add_argument("ckpt", metavar="CKPT", help="official Lightning .ckpt (read without running pickled code)")
    p.add_argument("--config", help="the official model config (YAML or JSON); default: the official preset")
    p.add_argument("--out", required=True, help="model folder to write (config.json + model.safetensors)")
    p.add_argument("--raw-weights", action="store_true", help="use the raw UNet weights, not the EMA ones")


def _add_generation(parser, thumbnail_size: int) -> None:
    """A flag per JobOptions field (generate and batch take the same), and the thumbnail's."""
    add_job_options(parser)
    parser.add_argument("--no-thumbnail", action="store_true", help="skip the scene thumbnail")
    parser.add_argument("--thumbnail-size", type=_int_in(16, 4096), default=thumbnail_size,
                        help=f"thumbnail size in pixels (default {thumbnail_size})")


def add_job_options(parser, names: tuple[str, ...] | None = None) -> None:
    """The flag of each JobOptions field (of those `names`), with its default, help and check; the
    delivery and thumbnail fields have flags of their own (delivery/arguments.py, --no-thumbnail)."""
    for f in fields(JobOptions):
        meta = f.metadata
        if "help" not in meta or (names is not None and f.name not in names):
            continue
        extra = {key: meta[key] for key in ("choices", "metavar") if key in meta}
        if "parse" in meta:
            extra["type"] = checks.argparse_type(meta["parse"])
        parser.add_argument("--" + f.name.replace("_", "-"), default=f.default, help=meta["help"], **extra)


def job_options(args: argparse.Namespace) -> JobOptions:
    """The JobOptions of parsed generate or batch flags."""
    flags = {f.name: getattr(args, f.name) for f in fields(JobOptions) if "help" in f.metadata}
    return JobOptions(**flags, delivery=delivery_from_arguments(args), thumbnail=not args.no_thumbnail,
                      thumbnail_size=args.thumbnail_size)


def _int_in(lo: int, hi: int | None = None, multiple: int = 1):
    return checks.argparse_type(checks.whole_number(lo, hi, multiple))


def _real_in(lo: float, hi: float, open_low: bool = False):
    return checks.argparse_type(checks.real_number(lo, hi, open_low))


_device, _model = checks.argparse_type(checks.device), checks.argparse_type(checks.model_folder)


def _shard(text: str) -> tuple[int, int]:
    index, _, count = text.partition("/")
    try:
        i, n = int(index), int(count)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--shard must be I/N, got {text!r}") from None
    if n < 1 or not 0 <= i < n:
        raise argparse.ArgumentTypeError(f"--shard {text}: need 0 <= I < N")
    return i, n
