"""`matfuse-usd`: thin commands over the package. Exit 0 ok, 1 some request failed, 2 usage error."""

from __future__ import annotations

import argparse
import functools
import math
import re
import sys
import traceback
from pathlib import Path

from .delivery.arguments import add_delivery_arguments, delivery_from_arguments
from .errors import UsageError
from .request import (DEFAULT_MAX_IMAGE_PIXELS, DEFAULT_MAX_RESOLUTION, MAX_EXTENT, MAX_GUIDANCE, MAX_SEED, MAX_STEPS,
                      SAMPLERS)

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


def _cmd_requests(args) -> int:
    from .usd.requests import describe, read_requests
    from .usd.scene import composition_warnings, open_scene

    stage = open_scene(args.scene)
    for warning in composition_warnings(stage):
        print(f"WARN {warning}", file=sys.stderr)
    scan = read_requests(stage, max_resolution=args.max_resolution, max_image_pixels=args.max_image_pixels)
    for request in scan.requests:
        print(describe(request))
    for warning in scan.warnings:
        print(f"WARN {warning}", file=sys.stderr)
    for error in scan.errors:
        print(f"ERR {error}", file=sys.stderr)
    print(f"{len(scan.requests)} valid, {len(scan.errors)} invalid request(s)")
    return EXIT_FAILED if scan.errors else EXIT_OK


def _cmd_import_maps(args) -> int:
    from .usd.import_maps import import_maps
    from .usd.scene import open_scene

    from .delivery import Delivery
    from .generate import complete_maps
    complete = None if args.no_generate else functools.partial(
        complete_maps, tileable=not args.clamp, model=args.model or "default", seed=args.seed, steps=args.steps,
        device=args.device)
    out = import_maps(open_scene(args.scene), args.maps_dir, args.prim, args.out,
                      tileable=not args.clamp, delivery=Delivery(texture_format=args.format), complete=complete)
    for prim, material in out.materials.items():
        print(f"{prim} -> {material}")
    print(f"wrote {out.root_layer}")
    return EXIT_OK


def _cmd_generate(args) -> int:
    from .generate import generate_scene
    from .job import thumbnail_for_output

    result = generate_scene(args.scene, args.out, _job_options(args), progress=sys.stderr.isatty() and not args.quiet,
                            delivery=delivery_from_arguments(args))
    for line in result.lines:
        print(line)
    for warning in result.warnings:
        print(f"WARN {warning}", file=sys.stderr)
    for error in result.errors:
        print(f"ERR {error}", file=sys.stderr)
    if result.output:
        print(f"wrote {result.output.root_layer}")
        for extra in result.output.extras:
            print(f"wrote {extra}")
        if not args.no_thumbnail:
            image, skipped = thumbnail_for_output(result.output, args.thumbnail_size)
            print(f"thumbnail {image}") if image else print(f"WARN {skipped}", file=sys.stderr)
    return EXIT_FAILED if result.errors else EXIT_OK


def _job_options(args):
    """The generation, runtime and limit flags shared by generate and batch, as JobOptions."""
    from .job import JobOptions
    from .model.pipeline import cpu_has_bf16, resolve_device
    if args.dtype == "bf16" and resolve_device(args.device).type == "cpu" and cpu_has_bf16() is False:
        raise UsageError("--dtype bf16: this CPU has no bf16 instructions (emulated bf16 is several times "
                         "slower than fp32); use --dtype fp32")
    return JobOptions(model=args.model, steps=args.steps, guidance=args.guidance, seed=args.seed, sampler=args.sampler,
                      resolution=args.resolution, extent=args.extent, device=args.device, dtype=args.dtype,
                      backend=args.backend, feature_cache=args.feature_cache, clip_dir=args.clip_dir,
                      max_resolution=args.max_resolution,
                      max_image_pixels=args.max_image_pixels)


def _cmd_thumbnail(args) -> int:
    from .preview.thumbnail import register_thumbnail, write_thumbnail, write_turntable
    from .usd.scene import open_scene
    from .usd.output import check_picture_target, is_output_layer

    open_scene(args.scene)  # a clear error for a missing or broken scene
    register = is_output_layer(args.scene) and not args.turntable
    check_picture_target(args.out, args.scene, register=register)
    if args.turntable:
        print(f"wrote {write_turntable(args.scene, args.out, args.turntable, size=args.size, exposure=args.exposure)}")
        return EXIT_OK
    image = write_thumbnail(args.scene, args.out, size=args.size, camera=args.camera, exposure=args.exposure)
    print(f"wrote {image}")
    if register:
        register_thumbnail(args.scene, image)
        print(f"registered on the default prim of {args.scene}")
    return EXIT_OK


def _cmd_preview(args) -> int:
    from .preview.sheet import contact_sheet
    from .usd.output import check_picture_target
    if not Path(args.source).is_dir():
        from .usd.scene import open_scene
        open_scene(args.source)  # a clear error for a missing or broken scene
    check_picture_target(args.out, args.source)
    written = contact_sheet(args.source, args.out, per_page=args.per_page)
    for sheet in written if isinstance(written, list) else [written]:
        print(f"wrote {sheet}")
    return EXIT_OK


def _cmd_export(args) -> int:
    from .delivery.export import export_library
    for folder in export_library(args.source, args.to):
        print(f"wrote {folder}")
    return EXIT_OK


def _cmd_eval(args) -> int:
    import json

    from .evaluate import evaluate
    if args.real_only and not args.real:
        raise UsageError("--real-only needs --real FOLDER")
    report = evaluate(args.model, out=args.out, vq_count=args.vq_samples, count=args.samples, steps=args.steps,
                      device=args.device, sampler=args.sampler, backend=args.backend,
                      feature_cache=args.feature_cache, real=args.real, real_only=args.real_only)
    print(json.dumps(report, indent=2))
    return EXIT_OK


def _cmd_batch(args) -> int:
    import dataclasses

    from .batch import BatchOptions, run_batch

    options = BatchOptions(args.out, **dataclasses.asdict(_job_options(args)),
                           force=args.force, thumbnail=not args.no_thumbnail, thumbnail_size=args.thumbnail_size,
                           usdz=args.usdz, delivery=delivery_from_arguments(args))
    reports = run_batch(args.inputs, options, jobs=args.jobs, shard=args.shard, report_path=args.report)
    return EXIT_FAILED if any(r.status == "ERR" for r in reports) else EXIT_OK


def _cmd_batch_report(args) -> int:
    from .batch import check_report_path
    from .reports import merge_reports, write_merged
    check_report_path(Path(args.out))
    merged = merge_reports(args.reports)
    for scene in merged.scenes:
        print(scene.line())
    for problem in merged.problems:
        print(f"ERR  {problem}")
    print(merged.summary())
    print(f"wrote {write_merged(merged, args.out)}")
    return EXIT_FAILED if merged.failed else EXIT_OK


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
                        help="where the UNet runs: onnx (ONNX Runtime, CPU fp32, ~1.4x eager), eager (PyTorch), "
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


def _cmd_convert_checkpoint(args) -> int:
    from .model.checkpoint import convert_official_checkpoint, load_official_config

    folder = convert_official_checkpoint(args.ckpt, load_official_config(args.config), args.out,
                                         use_ema=not args.raw_weights)
    print(f"wrote {folder}")
    return EXIT_OK


def _cmd_train(args) -> int:
    from .train.config import LDMTrainConfig, VQTrainConfig
    try:
        config = (VQTrainConfig if args.stage == "vq" else LDMTrainConfig).from_namespace(args)
    except ValueError as err:
        raise UsageError(str(err)) from None
    if args.stage == "vq":
        from .train.vq import train_vq
        train_vq(config)
    else:
        from .train.ldm import train_ldm
        train_ldm(config)
    return EXIT_OK


def _add_train_parser(commands) -> None:
    from .train.config import LDMTrainConfig, VQTrainConfig, add_arguments
    p = commands.add_parser("train", help="train the VQ-GAN or the diffusion model (torchrun-ready)")
    stages = p.add_subparsers(dest="stage", required=True, metavar="STAGE")
    for stage, text, config in (("vq", "the multi-encoder VQ-GAN", VQTrainConfig),
                                ("ldm", "the conditioned latent diffusion UNet", LDMTrainConfig)):
        add_arguments(stages.add_parser(stage, help=f"train {text}; resumes from OUT/state.pt"), config)
    p.set_defaults(run=_cmd_train)


class _Parser(argparse.ArgumentParser):
    """Usage errors as one line (the full usage is one --help away), exit 2."""

    def error(self, message: str):
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="matfuse-usd", description=__doc__.splitlines()[0])
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = commands.add_parser("requests", help="list the material requests of a scene and their errors")
    p.add_argument("scene")
    p.add_argument("--max-resolution", type=_int_in(8, None, 8), default=DEFAULT_MAX_RESOLUTION,
                   help=f"resolution cap (default {DEFAULT_MAX_RESOLUTION})")
    p.add_argument("--max-image-pixels", type=_int_in(1), default=DEFAULT_MAX_IMAGE_PIXELS,
                   help=f"largest sketch, image or mask in pixels (default {DEFAULT_MAX_IMAGE_PIXELS} = 8192^2)")
    p.set_defaults(run=_cmd_requests)

    p = commands.add_parser("import-maps", help="bind a material made from a folder of maps")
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
    p.set_defaults(run=_cmd_import_maps)

    p = commands.add_parser("generate", help="generate every requested material of a scene")
    p.add_argument("scene")
    p.add_argument("--out", required=True, help="output folder")
    _add_generation(p, thumbnail_size=512)
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    add_delivery_arguments(p)
    p.set_defaults(run=_cmd_generate)

    p = commands.add_parser("thumbnail", help="render a scene thumbnail (registered when SCENE is an output)")
    p.add_argument("scene")
    p.add_argument("--out", required=True, help="image file to write (.png)")
    p.add_argument("--size", type=_int_in(16, 4096), default=512, help="square size in pixels (16..4096)")
    p.add_argument("--camera", help="camera prim path (default: automatic three-quarter view)")
    p.add_argument("--exposure", type=_real_in(-64, 64), metavar="EV",
                   help="exposure in EV applied to the lights as authored (default: metered, the median lit "
                        "foreground luminance to mid-grey, plus the camera's authored exposure)")
    p.add_argument("--turntable", type=_int_in(1, 360), metavar="N",
                   help="N views around the scene at one exposure: a GIF when --out ends in .gif, else a strip")
    p.set_defaults(run=_cmd_thumbnail)

    p = commands.add_parser("preview", help="contact sheet of the generated materials (maps, tile, sphere)")
    p.add_argument("source", metavar="SCENE_OR_MATERIAL_FOLDER")
    p.add_argument("--out", required=True, help="image file to write (.png)")
    p.add_argument("--per-page", type=_int_in(1, 1000), metavar="N",
                   help="at most N materials a sheet: OUT_001.png, OUT_002.png, ... (default: one sheet)")
    p.set_defaults(run=_cmd_preview)

    p = commands.add_parser("export", help="each generated material as a self-contained folder (maps in both "
                                           "normal conventions, .mtlx, .glb, preview, material.json)")
    p.add_argument("source", metavar="OUTPUT_SCENE_OR_MATERIAL_FOLDER")
    p.add_argument("--to", required=True, metavar="FOLDER", help="library folder; one subfolder per material")
    p.set_defaults(run=_cmd_export)

    p = commands.add_parser("eval", help="evaluate a model on held-out procedural materials")
    p.add_argument("--model", default="default", help="'default' or a model folder")
    p.add_argument("--out", help="write the report as JSON here")
    p.add_argument("--vq-samples", type=int, default=32, help="held-out materials for the VQ round trip")
    p.add_argument("--samples", type=int, default=12, help="generated samples per conditional test")
    p.add_argument("--steps", type=_int_in(1, MAX_STEPS), default=25, help="sampling steps for the generated samples")
    p.add_argument("--sampler", choices=SAMPLERS, default="ddim")
    p.add_argument("--device", type=_device, default="auto")
    p.add_argument("--real", metavar="FOLDER",
                   help="also evaluate a folder of real materials (official layout: one folder per material)")
    p.add_argument("--real-only", action="store_true", help="with --real: skip the procedural figures")
    _add_backend(p)
    p.set_defaults(run=_cmd_eval)

    p = commands.add_parser("batch", help="generate materials for many scenes (folders searched recursively)")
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
    p.set_defaults(run=_cmd_batch)

    p = commands.add_parser("batch-report", help="merge the reports of a farm job's batch shards",
                            description="Merge the JSON reports of `batch --report` (one per shard) into one, "
                                        "one line per scene; exit 1 when any scene failed or a report is missing.")
    actions = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    merge = actions.add_parser("merge", help="merge shard reports into one")
    merge.add_argument("reports", nargs="+", metavar="REPORT", help="the shards' report files")
    merge.add_argument("--out", required=True, help="the merged report to write (JSON)")
    p.set_defaults(run=_cmd_batch_report)

    p = commands.add_parser("convert-checkpoint", help="convert an official MatFuse checkpoint to a model folder")
    p.add_argument("ckpt", metavar="CKPT", help="official Lightning .ckpt (read without running pickled code)")
    p.add_argument("--config", help="the official model config (YAML or JSON); default: the official preset")
    p.add_argument("--out", required=True, help="model folder to write (config.json + model.safetensors)")
    p.add_argument("--raw-weights", action="store_true", help="use the raw UNet weights, not the EMA ones")
    p.set_defaults(run=_cmd_convert_checkpoint)

    _add_train_parser(commands)
    return parser


def main(argv: list[str] | None = None) -> int:
    """The command line; the only place the package handles Ctrl-C (imported by a host, it leaves
    Ctrl-C to the host): an interrupt at any point of a command is one line and exit 130."""
    import signal
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        args = build_parser().parse_args(argv)
    except KeyboardInterrupt:
        print("matfuse-usd: interrupted", file=sys.stderr)
        return 130
    from .errors import MatfuseError, OutputError, printable
    try:
        return args.run(args)
    except KeyboardInterrupt:
        print("matfuse-usd: interrupted", file=sys.stderr)
        return 130
    except Exception as err:  # one line per error; the traceback only when asked for
        if args.debug:
            traceback.print_exc()
        if isinstance(err, MatfuseError):
            print(f"matfuse-usd: error: {err}", file=sys.stderr)
            refused = isinstance(err, UsageError) or (isinstance(err, OutputError) and err.refused)
            return EXIT_USAGE if refused else EXIT_FAILED
        text = " ".join(str(err).split()) or "(no message)"
        print(f"matfuse-usd: error: {type(err).__name__}: {printable(text)}", file=sys.stderr)
        return EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())
