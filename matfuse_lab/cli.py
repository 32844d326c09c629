"""`python -m matfuse_lab train vq|ldm` and `python -m matfuse_lab eval`: training and held-out figures.

Run from a checkout (the lab is not installed with the plug-in). Exit 0 ok, 1 failed, 2 usage error;
errors are one line, as the plug-in's commands give them."""

from __future__ import annotations

import argparse
import json
import signal
import sys

from matfuse_usd import checks
from matfuse_usd.cli import error_exit
from matfuse_usd.errors import UsageError
from matfuse_usd.limits import MAX_STEPS, SAMPLERS
from matfuse_usd.parser import EXIT_OK, OneLineParser, add_job_options

from .train.config import LDMTrainConfig, VQTrainConfig, add_arguments


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="python -m matfuse_lab", description=__doc__.split("\n")[0])
    parser.add_argument("--debug", action="store_true", help="print the traceback of an error")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    p = commands.add_parser("train", help="train the VQ-GAN or the diffusion model (torchrun-ready)",
                            description="Train a model folder: the VQ-GAN first, then the diffusion UNet on its latents. "
                                        "Runs under torchrun on several GPUs; resumes from OUT/state.pt.")
    stages = p.add_subparsers(dest="stage", required=True, metavar="STAGE")
    for stage, text, config in (("vq", "the multi-encoder VQ-GAN", VQTrainConfig),
                                ("ldm", "the conditioned latent diffusion UNet", LDMTrainConfig)):
        add_arguments(stages.add_parser(stage, help=f"train {text}; resumes from OUT/state.pt",
                                         description=f"Train {text}; resumes from OUT/state.pt."), config)
    p = commands.add_parser("eval", help="evaluate a model on held-out procedural materials",
                            description="Evaluate a model: VQ round trip, palette, sketch and text control on held-out "
                                        "procedural materials, and optionally on a folder of real ones; prints JSON.")
    p.add_argument("--model", default="default", help="'default' or a model folder")
    p.add_argument("--out", help="write the report as JSON here")
    p.add_argument("--vq-samples", type=int, default=32, help="held-out materials for the VQ round trip")
    p.add_argument("--samples", type=int, default=12, help="generated samples per conditional test")
    p.add_argument("--steps", type=checks.argparse_type(checks.whole_number(1, MAX_STEPS)), default=25,
                   help="sampling steps for the generated samples")
    p.add_argument("--sampler", choices=SAMPLERS, default="ddim", help="sampler of the generated samples (default ddim, the paper's)")
    p.add_argument("--device", type=checks.argparse_type(checks.device), default="auto", help="auto, cpu, cuda, cuda:N or mps")
    p.add_argument("--real", metavar="FOLDER",
                   help="also evaluate a folder of real materials (official layout: one folder per material)")
    p.add_argument("--real-only", action="store_true", help="with --real: skip the procedural figures")
    add_job_options(p, ("backend", "feature_cache", "dtype"))
    return parser


def train(args) -> int:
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


def evaluate(args) -> int:
    from matfuse_usd.model.devices import device_problem

    from .evaluate import evaluate as run_evaluation
    if args.real_only and not args.real:
        raise UsageError("--real-only needs --real FOLDER")
    if device_problem(args.device):
        raise UsageError(f"--device {args.device}: {device_problem(args.device)}")
    report = run_evaluation(args.model, out=args.out, vq_count=args.vq_samples, count=args.samples, steps=args.steps,
                            device=args.device, sampler=args.sampler, backend=args.backend,
                            feature_cache=args.feature_cache, dtype=args.dtype, real=args.real,
                            real_only=args.real_only)
    print(json.dumps(report, indent=2))
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    signal.signal(signal.SIGINT, signal.default_int_handler)
    args = build_parser().parse_args(argv)
    try:
        return {"train": train, "eval": evaluate}[args.command](args)
    except KeyboardInterrupt:
        print("matfuse-lab: interrupted", file=sys.stderr)
        return 130
    except Exception as err:
        return error_exit(err, "matfuse-lab", args.debug)


if __name__ == "__main__":
    sys.exit(main())
