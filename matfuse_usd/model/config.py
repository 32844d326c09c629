"""Model configuration: one dataclass tree, saved as `config.json` beside the weights.

Presets: `official` matches the published MatFuse checkpoint (matfuse-ldm-vq_f8.yaml);
`tiny` is the reduced configuration of the compatibility fixtures, for tests.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

MAPS = 4  # diffuse, normal, roughness, specular: one encoder and one codebook each


@dataclass
class VQConfig:
    ch: int = 128
    ch_mult: tuple[int, ...] = (1, 1, 2, 4)  # 4 levels: f = 8
    num_res_blocks: int = 2
    z_channels: int = 256
    # Latent channels per map: one value for all four (the official model: 3), or one per map
    # (diffuse, normal, roughness, specular), so a narrow model can spend its channels where the
    # information is (a constant specular map needs fewer than a coloured, textured diffuse map).
    embed_dim: int | tuple[int, ...] = 3
    n_embed: int = 4096  # codebook size per map
    in_channels: int = 3  # per encoder
    out_ch: int = 12  # the shared decoder outputs all four maps
    # Self-attention in the encoders' and decoder's mid-blocks (the official model has it). Without
    # it the VQ is fully convolutional: trained on small crops, it behaves the same on 256² maps.
    mid_attention: bool = True
    # "zeros" (the official model) or "replicate": with zero padding, GroupNorm statistics of a
    # near-constant map come from its borders, so a VQ trained on crops fails on full maps.
    padding: str = "zeros"
    # GroupNorm groups. At 32 groups a 32-channel level is an instance norm, which erases each
    # channel's per-image mean: a narrow decoder then cannot say "this map is one constant colour".
    norm_groups: int = 32

    def __post_init__(self):
        if isinstance(self.embed_dim, tuple) and len(self.embed_dim) != MAPS:
            raise ValueError(f"VQ embed_dim needs one value per map ({MAPS}), got {list(self.embed_dim)}")

    @property
    def block_out_channels(self) -> list[int]:
        return [self.ch * m for m in self.ch_mult]

    @property
    def embed_dims(self) -> tuple[int, ...]:
        return self.embed_dim if isinstance(self.embed_dim, tuple) else (self.embed_dim,) * MAPS

    @property
    def latent_slices(self) -> list[slice]:
        """Each map's channels in the concatenated latent."""
        ends = [sum(self.embed_dims[:i + 1]) for i in range(MAPS)]
        return [slice(end - d, end) for end, d in zip(ends, self.embed_dims)]

    @property
    def latent_channels(self) -> int:
        return sum(self.embed_dims)

    @property
    def downsample(self) -> int:
        return 2 ** (len(self.ch_mult) - 1)


@dataclass
class UNetConfig:
    model_channels: int = 256
    channel_mult: tuple[int, ...] = (1, 2, 4)
    num_res_blocks: int = 2
    attention_resolutions: tuple[int, ...] = (4, 2, 1)  # LDM naming: downsampling factors with attention
    num_head_channels: int = 32
    transformer_depth: int = 1
    context_dim: int = 512
    in_channels: int = 16  # 12 latent + 4 sketch feature channels
    out_channels: int = 12
    # A texel-density condition (not in the official model): how many output pixels one native
    # pixel spans, embedded like the timestep and added to its embedding (diffusers' "timestep"
    # class embedding), so the detail pass of a 2048^2 extent-1 material draws at its own scale.
    density_condition: bool = False

    @property
    def block_out_channels(self) -> list[int]:
        return [self.model_channels * m for m in self.channel_mult]

    @property
    def attention_levels(self) -> list[bool]:
        return [2 ** i in self.attention_resolutions for i in range(len(self.channel_mult))]

    @property
    def heads(self) -> list[int]:
        # diffusers' `attention_head_dim` must be the number of heads per level for LDM weights.
        return [c // self.num_head_channels for c in self.block_out_channels]


@dataclass
class ConditionConfig:
    palette_colours: int = 5
    palette_hidden: int = 64
    sketch_channels: int = 4
    # "clip": OpenAI CLIP ViT-B/16 towers from a local folder (the official model);
    # "offline": the MiniLM sentence encoder shipped on PyPI + a small trained image encoder.
    prompt_encoder: str = "clip"
    text_embed_dim: int = 384  # offline: MiniLM output, projected to context_dim
    image_size: int = 64  # offline image encoder input
    image_channels: int = 32  # offline image encoder width


@dataclass
class ScheduleConfig:
    timesteps: int = 1000
    linear_start: float = 0.0015
    linear_end: float = 0.0195
    scale_factor: float = 1.0
    # What the UNet outputs, in diffusers' names: "epsilon" (the noise; the official model) or
    # "v_prediction" (v = sqrt(a_t) noise - sqrt(1 - a_t) x0, Salimans & Ho 2022), which is
    # nearly -x0 at high noise, where an epsilon model's x0 estimate divides its error by sqrt(a_t).
    prediction_type: str = "epsilon"


@dataclass
class MatFuseConfig:
    vq: VQConfig = field(default_factory=VQConfig)
    unet: UNetConfig = field(default_factory=UNetConfig)
    conditions: ConditionConfig = field(default_factory=ConditionConfig)
    schedule: ScheduleConfig = field(default_factory=ScheduleConfig)
    resolution: int = 256  # training resolution of the maps
    name: str = "matfuse"

    def __post_init__(self):
        latent, sketch = self.vq.latent_channels, self.conditions.sketch_channels
        if (self.unet.in_channels, self.unet.out_channels) != (latent + sketch, latent):
            raise ValueError(f"the UNet's in/out channels must be {latent + sketch}/{latent} for a {latent}-channel "
                             f"VQ latent and {sketch} sketch channels, got {self.unet.in_channels}/"
                             f"{self.unet.out_channels}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "MatFuseConfig":
        if not isinstance(data, dict):
            raise ValueError(f"expected a JSON object of model settings, got a {type(data).__name__}")
        parts = {"vq": VQConfig, "unet": UNetConfig, "conditions": ConditionConfig, "schedule": ScheduleConfig}
        known = {f.name for f in fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"unknown model config keys: {', '.join(sorted(unknown))}")
        kwargs = {}
        for key, value in data.items():
            if key in parts:
                kwargs[key] = _dataclass_from(parts[key], value, key)
            else:
                kwargs[key] = _checked(cls, key, value, key)
        return cls(**kwargs)

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> "MatFuseConfig":
        return cls.from_dict(json.loads(Path(path).read_text()))


def _dataclass_from(kind, values: dict, key: str = ""):
    key = key or kind.__name__
    if not isinstance(values, dict):
        raise ValueError(f"'{key}' must be a JSON object, got a {type(values).__name__}")
    names = {f.name for f in fields(kind)}
    unknown = set(values) - names
    if unknown:
        raise ValueError(f"unknown {kind.__name__} keys: {', '.join(sorted(unknown))} (in '{key}')")
    return kind(**{k: _checked(kind, k, v, f"{key}.{k}") for k, v in values.items()})


_KINDS = {"int": "a whole number", "float": "a number", "bool": "true or false", "str": "a string",
          "tuple[int, ...]": "a list of whole numbers"}


def _checked(kind, name: str, value, where: str):
    """`value` for the field `name` of `kind` when it has the field's type (a list becomes a tuple);
    else ValueError naming the key, so a config file with "resolution": "256" is refused when loaded,
    not when a request first needs the value."""
    annotation = next(f.type for f in fields(kind) if f.name == name)
    allowed = [part.strip() for part in str(annotation).split("|")]
    number = lambda v, types: isinstance(v, types) and not isinstance(v, bool)  # noqa: E731
    tests = {"int": lambda v: number(v, int), "float": lambda v: number(v, (int, float)),
             "bool": lambda v: isinstance(v, bool), "str": lambda v: isinstance(v, str),
             "tuple[int, ...]": lambda v: isinstance(v, (list, tuple)) and all(number(x, int) for x in v)}
    if any(part not in tests for part in allowed) or any(tests[part](value) for part in allowed):
        return tuple(value) if isinstance(value, list) else value
    wanted = " or ".join(_KINDS[part] for part in allowed)
    raise ValueError(f"'{where}' must be {wanted}, got {json.dumps(value)[:40]}")


def from_official(config: dict) -> MatFuseConfig:
    """From the official repository's configuration (its YAML, loaded, or the same as JSON)."""
    params = config["model"]["params"]
    unet = params["unet_config"]["params"]
    vq = params["first_stage_config"]["params"]
    dd = vq["ddconfig"]
    cond = params["cond_stage_config"]["params"]
    palette = cond.get("palette_proj_config", {}).get("params", {})
    sketch = cond.get("binary_encoder_config", {}).get("params", {})
    if dd.get("attn_resolutions"):
        raise ValueError("VQ attention outside the middle block is not part of the MatFuse architecture")
    if unet.get("num_head_channels", -1) == -1:
        raise ValueError("only num_head_channels-style UNet configs are supported")
    return MatFuseConfig(
        vq=VQConfig(ch=dd["ch"], ch_mult=tuple(dd["ch_mult"]), num_res_blocks=dd["num_res_blocks"],
                    z_channels=dd["z_channels"], embed_dim=vq["embed_dim"], n_embed=vq["n_embed"],
                    in_channels=dd["in_channels"], out_ch=dd["out_ch"]),
        unet=UNetConfig(model_channels=unet["model_channels"], channel_mult=tuple(unet["channel_mult"]),
                        num_res_blocks=unet["num_res_blocks"],
                        attention_resolutions=tuple(unet["attention_resolutions"]),
                        num_head_channels=unet["num_head_channels"], transformer_depth=unet["transformer_depth"],
                        context_dim=unet["context_dim"], in_channels=unet["in_channels"],
                        out_channels=unet["out_channels"]),
        conditions=ConditionConfig(palette_hidden=palette.get("hid_ch", 64),
                                   sketch_channels=sketch.get("out_channels", 4), prompt_encoder="clip"),
        schedule=ScheduleConfig(timesteps=params.get("timesteps", 1000), linear_start=params["linear_start"],
                                linear_end=params["linear_end"], scale_factor=float(params.get("scale_factor", 1.0)),
                                prediction_type=_official_prediction(params.get("parameterization", "eps"))),
        resolution=dd["resolution"],
        name="matfuse-official",
    )


def _official_prediction(parameterization: str) -> str:
    names = {"eps": "epsilon", "v": "v_prediction"}
    if parameterization not in names:
        raise ValueError(f"parameterization {parameterization!r} is not supported (expected 'eps' or 'v')")
    return names[parameterization]


def official() -> MatFuseConfig:
    return MatFuseConfig(name="matfuse-official")


def tiny() -> MatFuseConfig:
    """The compatibility fixtures' reduced model (64 px maps, 8x8 latents)."""
    return MatFuseConfig(
        vq=VQConfig(ch=32, ch_mult=(1, 1, 1, 1), num_res_blocks=1, z_channels=16, n_embed=64),
        unet=UNetConfig(model_channels=32, channel_mult=(1, 1, 2), num_res_blocks=1, num_head_channels=8,
                        context_dim=64),
        conditions=ConditionConfig(palette_hidden=64, prompt_encoder="offline", image_channels=8),
        resolution=64, name="matfuse-tiny")


def small() -> MatFuseConfig:
    """The package's shipped model: MatFuse's design at a width two CPU cores can train."""
    return MatFuseConfig(
        vq=VQConfig(ch=32, ch_mult=(1, 2, 2, 4), num_res_blocks=1, z_channels=64, n_embed=512,
                    mid_attention=False, padding="replicate", norm_groups=8),
        unet=UNetConfig(model_channels=64, channel_mult=(1, 2, 3), num_res_blocks=1, attention_resolutions=(2, 4),
                        num_head_channels=32, context_dim=256),
        conditions=ConditionConfig(prompt_encoder="offline", image_channels=32),
        resolution=256, name="matfuse-small")


PRESETS = {"official": official, "tiny": tiny, "small": small}
