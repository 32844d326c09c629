"""matfuse-usd: generated PBR materials for USD scenes (MatFuse). Exit 0 ok, 1 some request failed, 2 usage error.

Thin commands over the package: each parses its flags and calls one function. Imported inside
functions: each command's own modules, so that `--help` and a refused argument load neither
torch, USD nor the renderer."""

from __future__ import annotations

import atexit
import functools
import os
import signal
import sys
import traceback
from pathlib import Path

from .checks import is_system_folder
from .errors import MatfuseError, OutputError, Terminated, UsageError, printable, raise_on_sigterm
from .parser import EXIT_FAILED, EXIT_OK, EXIT_USAGE, build_parser, job_options


def _cmd_requests(args) -> int:
    from .usd.reader import describe, describe_reading, read_requests
    from .usd.scene import composition_warnings, open_scene

    stage = open_scene(args.scene)
    for warning in composition_warnings(stage):
        print(f"WARN {warning}", file=sys.stderr)
    scan = read_requests(stage, max_resolution=args.max_resolution, max_image_pixels=args.max_image_pixels)
    for request in scan.requests:
        print(describe(request))
        if reading := describe_reading(request):
            print(f"    {reading}")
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
    if not args.no_generate:
        _check_device(args.device)
    complete = None if args.no_generate else functools.partial(
        complete_maps, tileable=not args.clamp, model=args.model or "default", seed=args.seed, steps=args.steps,
        device=args.device)
    out = import_maps(open_scene(args.scene), args.maps_dir, args.prim, args.out,
                      tileable=not args.clamp, delivery=Delivery(texture_format=args.format), complete=complete,
                      max_pixels=args.max_image_pixels)
    for prim, material in out.materials.items():
        print(f"{prim} -> {material}")
    print(f"wrote {out.root_layer}")
    return EXIT_OK


def _cmd_generate(args) -> int:
    from .preview.renderer_process import renderer_started

    with renderer_started(enabled=not args.no_thumbnail):  # its imports on the other core while torch's run here
        return _generate(args)


def _generate(args) -> int:
    from .generate import generate_scene

    def made(line: str, done: int, count: int) -> None:  # progress, also in a log file
        print(f"[{done}/{count}] {line}", file=sys.stderr)

    result = generate_scene(args.scene, args.out, _job_options(args), progress=sys.stderr.isatty() and not args.quiet,
                            on_made=None if args.quiet else made)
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
        if result.output.thumbnail:
            print(f"thumbnail {result.output.thumbnail}")
    return EXIT_FAILED if result.errors else EXIT_OK


def _check_picture_name(out: str, suffixes: tuple[str, ...]) -> None:
    if Path(out).is_dir():  # refused by check_picture_target, which names it a folder
        return
    if Path(out).suffix.lower() not in suffixes:
        raise UsageError(f"--out {out}: a picture's name ends in {' or '.join(suffixes)}")


def _check_device(device: str) -> None:
    from .model.devices import device_problem
    problem = device_problem(device)
    if problem:
        raise UsageError(f"--device {device}: {problem}")


def _job_options(args):
    """The generation, runtime and limit flags shared by generate and batch, as JobOptions."""
    from .model.devices import cpu_has_bf16, resolve_device
    _check_device(args.device)
    if args.dtype == "bf16" and resolve_device(args.device).type == "cpu" and cpu_has_bf16() is False:
        raise UsageError("--dtype bf16: this CPU has no bf16 instructions (emulated bf16 is several times "
                         "slower than fp32); use --dtype fp32")
    return job_options(args)


def _cmd_thumbnail(args) -> int:
    from .preview.thumbnail import register_thumbnail, write_thumbnail, write_turntable
    from .usd.scene import open_scene
    from .usd.output import check_picture_target, is_output_layer

    _check_picture_name(args.out, (".png", ".gif") if args.turntable else (".png",))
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
    _check_picture_name(args.out, (".png",))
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
    for folder in export_library(args.source, args.to, args.max_image_pixels):
        print(f"wrote {folder}")
    return EXIT_OK


def _cmd_batch(args) -> int:
    from .batch import run_batch

    reports = run_batch(args.inputs, args.out, _job_options(args), force=args.force, jobs=args.jobs, shard=args.shard,
                        report_path=args.report)
    return EXIT_FAILED if any(r.status == "ERR" for r in reports) else EXIT_OK


def _cmd_batch_report(args) -> int:
    from .reports import check_report_path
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


def _cmd_convert_checkpoint(args) -> int:
    from .model.checkpoint import convert_official_checkpoint, load_official_config

    folder = convert_official_checkpoint(args.ckpt, load_official_config(args.config), args.out,
                                         use_ema=not args.raw_weights)
    print(f"wrote {folder}")
    return EXIT_OK


def _refuse_early(args) -> None:
    """What the arguments alone refuse, answered before USD, torch or a model loads: a source scene
    that is not there, an output folder that is a system folder (exit 2). A batch's missing input is
    that input's failure, not the batch's (its other scenes still run)."""
    scene = getattr(args, "scene", None)
    if scene and not (Path(scene).exists() or Path(scene).is_symlink()):
        raise UsageError(f"{printable(scene)}: no such file")
    if args.command in ("generate", "batch", "import-maps") and is_system_folder(args.out):
        raise UsageError(f"--out {printable(args.out)}: refusing to write into a system folder; give a folder "
                         "of its own")
    if args.command == "import-maps" and not Path(args.maps_dir).is_dir():
        raise UsageError(f"{printable(args.maps_dir)}: not a folder of material maps")
    if args.command == "export":
        to = Path(args.to)
        if is_system_folder(to):
            raise UsageError(f"--to {printable(args.to)}: refusing to write into a system folder; give a folder "
                             "of its own")
        if (to.exists() or to.is_symlink()) and not to.is_dir():
            raise UsageError(f"--to {printable(args.to)}: exists and is not a folder")


def _command(args):
    """The function that runs the parsed command (looked up when called, so that it can be replaced)."""
    return {"requests": _cmd_requests, "import-maps": _cmd_import_maps, "generate": _cmd_generate,
            "batch": _cmd_batch, "batch-report": _cmd_batch_report, "thumbnail": _cmd_thumbnail,
            "preview": _cmd_preview, "export": _cmd_export,
            "convert-checkpoint": _cmd_convert_checkpoint}[args.command]


def main(argv: list[str] | None = None) -> int:
    """The command line; the only place the package handles Ctrl-C and SIGTERM (imported by a host,
    it leaves both to the host): an interrupt at any point of a command is one line and exit 130,
    a SIGTERM one line and exit 143, each after this run's files and temporaries are removed."""
    signal.signal(signal.SIGINT, signal.default_int_handler)
    raise_on_sigterm()
    for name in ("stdout", "stderr"):  # started with one closed (2>&-): what it would say is dropped, not an error
        if getattr(sys, name) is None:
            setattr(sys, name, open(os.devnull, "w"))
    # Each result line as it is made, also into a file or a farm's log (Python buffers them there).
    if hasattr(sys.stdout, "reconfigure"):
        sys.stdout.reconfigure(line_buffering=True)
    try:
        args = build_parser().parse_args(argv)
    except KeyboardInterrupt:
        print("matfuse-usd: interrupted", file=sys.stderr)
        return 130
    try:
        _refuse_early(args)
        return _command(args)(args)
    except KeyboardInterrupt:
        print("matfuse-usd: interrupted", file=sys.stderr)
        return 130
    except Terminated:
        print("matfuse-usd: terminated", file=sys.stderr)
        return 143
    except Exception as err:
        return error_exit(err, "matfuse-usd", args.debug)


def error_exit(err: Exception, prog: str, debug: bool = False) -> int:
    """`err` reported as one line on stderr (the traceback only with `debug`) -> the exit status:
    2 for a usage error or an output refused before any work, else 1."""
    if debug:
        traceback.print_exc()
    if isinstance(err, MatfuseError):
        print(f"{prog}: error: {err}", file=sys.stderr)
        refused = isinstance(err, UsageError) or (isinstance(err, OutputError) and err.refused)
        return EXIT_USAGE if refused else EXIT_FAILED
    text = " ".join(str(err).split()) or "(no message)"
    print(f"{prog}: error: {type(err).__name__}: {printable(text)}", file=sys.stderr)
    return EXIT_FAILED


def run() -> None:
    """The console script: `main`, then a quick exit. Once a command's files are written and the
    exit functions have run (logging flushed, GL contexts released, worker processes joined), the
    interpreter's teardown of torch, ONNX Runtime and Mesa would take ~0.6 s more (a tenth of a
    cold `generate`) and change nothing on disk, so the process ends there."""
    code = main()
    atexit._run_exitfuncs()  # what a normal exit would run first, in the same order
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe or stream: nothing more can reach it
            pass
    os._exit(code)


if __name__ == "__main__":
    run()
