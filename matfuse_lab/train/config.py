"""What a training run is told: `VQTrainConfig` and `LDMTrainConfig`.

The command line is built from these fields (`python -m matfuse_lab train vq|ldm --help` lists them with the
help below), so the Python API and the CLI take the same settings by the same names:

    train_vq(VQTrainConfig(out="runs/vq", steps=20000, crop=128))
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

from matfuse_usd.checks import argparse_type
from matfuse_usd.errors import UsageError


def option(default, help: str, **meta):
    """A field with its command-line help; `choices`, `required` and `parse` (a checking type) go to argparse."""
    return field(default=default, metadata={"help": help, **meta})


def _seeds(text: str) -> str:
    start, colon, stop = text.partition(":")
    if not (colon and start.isdigit() and stop.isdigit() and int(start) < int(stop)):
        raise UsageError(f"{text!r} is not START:STOP (whole numbers, START < STOP)")
    return text


def _fold(text: str) -> str:
    parse_fold(text)
    return text


def parse_fold(text: str) -> tuple[int, int] | None:
    """'1/4' -> (1, 4): fold 1 of 4 held out (None for '')."""
    if not text:
        return None
    k, slash, n = text.partition("/")
    if not (slash and k.isdigit() and n.isdigit() and int(n) >= 2 and int(k) < int(n)):
        raise UsageError(f"{text!r} is not K/N, fold K of N held out (0 <= K < N, N >= 2), e.g. 0/4")
    return int(k), int(n)


def _densities(text: str) -> str:
    if text and not all(d.strip().isdigit() and int(d) >= 2 for d in text.split(",")):
        raise UsageError(f"{text!r} is not a list of whole texel densities >= 2, e.g. 2,4,8")
    return text


def parse_densities(text: str) -> list[int]:
    return [int(d) for d in text.split(",")] if text else []


def _family_weights(text: str) -> str:
    parse_family_weights(text)
    return text


def parse_family_weights(text: str) -> dict[str, float]:
    """'bark=3,grass=2.5' -> {'bark': 3.0, 'grass': 2.5} (the names are checked against the data's)."""
    weights = {}
    for part in filter(None, text.split(",")):
        name, equals, value = part.partition("=")
        try:
            weight = float(value)
        except ValueError:
            weight = -1.0
        if not (equals and name.strip() and weight > 0):
            raise UsageError(f"{text!r} is not a list of FAMILY=WEIGHT with positive weights, e.g. bark=3,grass=2")
        weights[name.strip()] = weight
    return weights


@dataclass
class TrainConfig:
    out: str = option("", "run folder (checkpoint, losses.csv, losses.png)", required=True)
    data: str = option("procedural", "'procedural' or a dataset folder")
    layout: str = option("matfuse", "dataset folder layout", choices=("matfuse", "matsynth"))
    train_seeds: str = option("0:1000", "procedural seeds START:STOP", parse=_seeds)
    size: int = option(256, "procedural map size")
    variants: bool = option(False, "procedural materials may take an adjective (wet, mossy, cracked, ...), a hue "
                                   "and more relief, named in their captions")
    real: str = option("", "also train on the real scans of this folder (fixtures/real-pbr's layout), in the "
                           "specular workflow, cropped at several scales, turned and mirrored")
    real_share: float = option(0.5, "with --real: the share of the training items that are real crops")
    hold_out: str = option("", "with --real: 'K/N' leaves out fold K of N (whole families, "
                              "real_pbr.family_folds) for judging the run", parse=_fold)
    steps: int = option(1000, "total steps (a resumed run continues to it)")
    batch: int = option(8, "batch size per process")
    lr: float = option(2e-4, "peak learning rate")
    warmup: int = option(100, "linear warm-up steps")
    cooldown: int = option(0, "decay the learning rate linearly to 0 over the last N steps before --steps "
                              "(0: constant after the warm-up); a resumed run may add it")
    cooldown_minutes: float = option(0.0, "with --minutes: decay the learning rate linearly to 0 over the last N "
                                          "minutes of the budget, so a run the clock stops ends annealed")
    seed: int = option(0, "seed")
    bf16: bool = option(False, "bf16 autocast")
    device: str = option("auto", "auto, cpu, cuda")
    log_every: int = option(10, "log the losses every N steps")
    save_every: int = option(100, "checkpoint every N steps")
    model_out: str | None = option(None, "write the finished model folder here (vq with --train decoder: the "
                                         "--init model folder with the new decoder)")
    fp16_weights: bool = option(False, "store the model folder's weights in fp16")
    minutes: float = option(0.0, "stop after this many minutes from the start (0: no limit), checkpointed and "
                                 "exported as at --steps; the same command resumes it")

    def __post_init__(self):
        if not self.out:
            raise UsageError("a training run needs an output folder (out)")
        if not 0 <= self.cooldown <= self.steps:
            raise UsageError(f"cooldown must be between 0 and steps ({self.steps}), not {self.cooldown}")
        if self.minutes < 0:
            raise UsageError(f"minutes must be >= 0 (0: no limit), not {self.minutes}")
        if self.cooldown_minutes and not 0 < self.cooldown_minutes <= self.minutes:
            raise UsageError(f"cooldown_minutes must be between 0 and minutes ({self.minutes:g}; it counts down "
                             f"the --minutes budget), not {self.cooldown_minutes:g}")
        _seeds(self.train_seeds)
        if not 0 < self.real_share < 1:
            raise UsageError(f"real_share is a share of the items, between 0 and 1 (exclusive), not {self.real_share}")
        if self.hold_out and not self.real:
            raise UsageError("hold_out leaves out a fold of --real: give the real folder too")
        parse_fold(self.hold_out)

    @classmethod
    def from_namespace(cls, namespace) -> "TrainConfig":
        return cls(**{f.name: getattr(namespace, f.name) for f in fields(cls)})


@dataclass
class VQTrainConfig(TrainConfig):
    config: str | None = option(None, "model preset or config.json (default: the --init run's or model's, else small)")
    init: str | None = option(None, "start a new run from the VQ weights of a run or model folder (fine-tuning; "
                                    "tensors whose name or shape differ start fresh)")
    crop: int = option(64, "random crop size")
    render_weight: float = option(1.0, "weight of the rendering loss")
    colour_weight: float = option(0.0, "weight of the L1 between 8x8-block mean colours of the diffuse maps")
    disc_start: int = option(50001, "step the PatchGAN switches on")
    disc_weight: float = option(0.5, "weight of the PatchGAN's loss")
    perceptual_weights: str | None = option(None, "local VGG16 state dict (torchvision layout)")
    perceptual_weight: float = option(1.0, "weight of the perceptual loss")
    restart_every: int = option(200, "re-seed unused codes every N steps")
    mix_maps: float = option(0.0, "probability that a training sample takes each map from another material of the "
                                  "batch, so the decoder reads every map from its own latent")
    legacy_commitment: bool = option(False, "beta on the codebook term, as the official checkpoint was trained")
    specular_colour_weight: float = option(0.0, "weight of the same block colour L1 on the specular maps (a metal's "
                                                "tint, which per-pixel L1 lets fade to grey)")
    encoder_lr: float = option(1.0, "the encoders', 1x1 convolutions' and codebooks' learning rate as a share of "
                                    "--lr (below 1 the latents stay nearer the --init model's, whose UNet reads them)")
    metal_tints: float = option(0.0, "with --real: the probability that a real crop's metal takes another tint (its "
                                     "albedo times a random colour where metallic), so tinted metals are seen")
    specular_tints: float = option(0.0, "the probability that a training sample's metal, procedural or real, takes "
                                        "another tint (where its specular rises above a dielectric's); the "
                                        "procedural metals are eight measured colours")
    specular_tint_hues: str = option("gain", "--specular-tints' colours: 'gain', the specular times 1 +- 0.35 per "
                                             "channel; 'measured', the Physically Based database's 32 metal "
                                             "hues, up to twice as saturated; 'any', any hue at any saturation",
                                     choices=("gain", "measured", "any"))
    train: str = option("all", "'decoder': freeze encoders and codebooks (keeps the latent space; needs --init)",
                        choices=("all", "decoder"))

    def __post_init__(self):
        super().__post_init__()
        if not 0 <= self.mix_maps <= 1:
            raise UsageError(f"mix_maps is a probability, between 0 and 1, not {self.mix_maps}")
        for name in ("metal_tints", "specular_tints"):
            if not 0 <= getattr(self, name) <= 1:
                raise UsageError(f"{name} is a probability, between 0 and 1, not {getattr(self, name)}")
        if not 0 < self.encoder_lr <= 1:
            raise UsageError(f"encoder_lr is a share of --lr, above 0 and at most 1, not {self.encoder_lr}")


@dataclass
class LDMTrainConfig(TrainConfig):
    vq: str = option("", "VQ run folder (its state.pt) or a model folder", required=True)
    config: str | None = option(None, "model preset or config.json (default small; the VQ part always from --vq)")
    init: str | None = option(None, "start a new run from the UNet and condition weights of a run or model folder "
                                    "(fine-tuning; tensors whose name or shape differ start fresh)")
    ema: float = option(0.999, "EMA decay of the saved weights")
    scale_factor: str = option("auto", "latent scale for the diffusion model; 'auto' = the --init "
                                            "model's when it shares --vq, else 1 / std of the latents (LDM)")
    flip_copies: bool = option(False, "also encode flipped copies once")
    prediction: str = option("epsilon", "what the UNet learns to output, for a new run: the noise (the paper's) "
                                        "or the velocity v", choices=("epsilon", "v_prediction"))
    high_noise_weight: float = option(1.0, "cap of the 1/alpha_t loss weight (1 = the paper's plain noise MSE)")
    tileable: bool = option(False, "train the UNet with wrap-around padding, as tileable sampling runs it "
                                   "(for seamless training materials)")
    densities: str = option("", "also train at these texel densities, e.g. 2,4,8: crops of procedural materials "
                                "rendered that many times larger (turns the UNet's density condition on)",
                            parse=_densities)
    density_seeds: str = option("0:240", "procedural seeds of the --densities crops START:STOP (one density "
                                         "each, in turn)", parse=_seeds)
    density_crops: int = option(4, "crops per --densities material")
    family_weights: str = option("", "draw the cached materials of these procedural families this many times "
                                     "as often as the others, e.g. bark=3,grass=3 (default: as the data holds them)",
                                 parse=_family_weights)
    short_captions: float = option(0.0, "share of the kept captions trained in another wording instead, as users "
                                        "write prompts: the noun, the colour and noun, or a paraphrase, drawn "
                                        "evenly ('velvet', 'red velvet', 'velvet, red, crushed'; procedural data)")

    def __post_init__(self):
        super().__post_init__()
        if not self.vq:
            raise UsageError("an LDM run needs the VQ it trains on (vq)")
        _densities(self.densities)
        _seeds(self.density_seeds)
        _family_weights(self.family_weights)
        if not 0 <= self.short_captions <= 1:
            raise UsageError(f"short_captions is a share, between 0 and 1, not {self.short_captions}")


def add_arguments(parser, config_class: type[TrainConfig]) -> None:
    """One `--name` per field of `config_class`, with its default, help and choices."""
    for f in fields(config_class):
        meta, flag = f.metadata, "--" + f.name.replace("_", "-")
        if isinstance(f.default, bool):
            parser.add_argument(flag, action="store_true", help=meta["help"])
            continue
        kind = type(f.default) if f.default is not None else str
        kwargs = {"type": argparse_type(meta.get("parse", kind)), "help": meta["help"]}
        if meta.get("required"):
            kwargs["required"] = True
        else:
            kwargs["default"] = f.default
        if "choices" in meta:
            kwargs["choices"] = meta["choices"]
        parser.add_argument(flag, **kwargs)
