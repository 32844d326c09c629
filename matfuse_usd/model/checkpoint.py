"""Model folders (`config.json` + `model.safetensors`) and conversion of official checkpoints.

Pickled checkpoints are never allowed to run code: they are read with torch's weights-only
unpickler, and any other object a Lightning checkpoint carries (callbacks, hyper-parameters)
becomes an inert placeholder that records its arguments and is never called.
"""

from __future__ import annotations

import importlib.util
import json
import os
import pickle
from pathlib import Path

import torch
import yaml
from safetensors import safe_open
from safetensors.torch import load_file, save_file
from torch import _weights_only_unpickler

from ..errors import MatfuseError
from .config import MAPS, MatFuseConfig, UNetConfig, from_official, official
from .conditions import OfflinePromptTowers
from .int8 import quantize_linears, transformer_linears
from .matfuse import MatFuseModel, store_autocast_weights

CONFIG_NAME, WEIGHTS_NAME = "config.json", "model.safetensors"
DEFAULT_MODEL = Path(__file__).resolve().parents[1] / "weights" / "default"  # the model shipped in the package
EMPTY_PROMPT_NAME = "empty_prompt.safetensors"  # the frozen text tower's features of "" (offline towers)
# Frozen hub towers inside official checkpoints: CLIP comes from its own local folder instead.
_FROZEN_PREFIXES = ("cond_stage_model.image_embed.", "cond_stage_model.text_embed.")
_TRAINING_ONLY_PREFIXES = ("loss.", "model_ema.")


class CheckpointError(MatfuseError, ValueError):
    """A model folder, checkpoint or config that cannot be read; the message names the file."""


def _read_safetensors(path: Path, skip: tuple[str, ...] = (), only: tuple[str, ...] = (),
                      cast: dict[str, torch.dtype] | None = None) -> dict:
    """The file's tensors; those whose keys start with a `skip` prefix as meta tensors of their shape
    and dtype (not read); with `only`, just the tensors under those prefixes. Tensors are mapped from
    the file, read as first used, except those in `cast` ({key: dtype}): read one at a time and
    converted, so that the file's format of them is never all in memory at once."""
    cast = cast or {}
    try:
        if not skip and not only and not cast:
            return load_file(str(path))
        with safe_open(str(path), framework="pt") as f, safe_open(str(path), framework="pt", backend="pread") as g:
            state = {}
            for key in f.keys():
                if only and not key.startswith(only):
                    continue
                if skip and key.startswith(skip):
                    view = f.get_slice(key)
                    dtype = _SAFETENSORS_DTYPES[view.get_dtype()]
                    state[key] = torch.empty(view.get_shape(), dtype=dtype, device="meta")
                elif key in cast:
                    state[key] = g.get_tensor(key).to(cast[key])
                else:
                    state[key] = f.get_tensor(key)
            return state
    except Exception as err:  # safetensors' own errors do not name the file
        raise CheckpointError(f"{path}: not a readable safetensors file ({' '.join(str(err).split())})") from None


_SAFETENSORS_DTYPES = {"F64": torch.float64, "F32": torch.float32, "F16": torch.float16, "BF16": torch.bfloat16,
                       "I64": torch.int64, "I32": torch.int32, "U8": torch.uint8, "BOOL": torch.bool}


# --- model folders --------------------------------------------------------------------------
def save_pretrained(model: MatFuseModel, folder: str | os.PathLike, dtype: torch.dtype | None = None) -> Path:
    """Writes config.json and model.safetensors atomically (temp names, then rename), and for the
    offline prompt towers empty_prompt.safetensors: MiniLM's features of the empty prompt, so that
    requests without a prompt never load MiniLM."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    def stored(key, value):  # the noise schedule stays float32: DDIM steps depend on it
        cast = dtype is not None and value.is_floating_point() and key != "alphas_cumprod"
        return (value.to(dtype) if cast else value).detach().contiguous().cpu()
    state = {k: stored(k, v) for k, v in model.state_dict().items()}
    tmp_weights = _temp_safetensors(state, folder / WEIGHTS_NAME, {"format": "pt", "name": model.config.name})
    tmp_config = folder / f".{CONFIG_NAME}.tmp"
    model.config.save(tmp_config)
    if isinstance(model.prompts, OfflinePromptTowers):
        empty = {"features": model.prompts.empty_prompt_features().float().contiguous()}
        os.replace(_temp_safetensors(empty, folder / EMPTY_PROMPT_NAME), folder / EMPTY_PROMPT_NAME)
    os.replace(tmp_weights, folder / WEIGHTS_NAME)
    os.replace(tmp_config, folder / CONFIG_NAME)
    return folder


def _temp_safetensors(tensors: dict, path: Path, metadata: dict | None = None) -> Path:
    """`tensors` written to a temporary name beside `path`, readable as the umask allows -> that name."""
    tmp = path.with_name(f".{path.name}.tmp")
    save_file(tensors, str(tmp), metadata=metadata)
    os.chmod(tmp, 0o666 & ~_umask())  # safetensors creates its file 0600; a shared model must be readable
    return tmp


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


ENCODER_KEYS = ("vq.encoders.", "vq.quant_convs.", "vq.codebooks.")  # what only encoding (edits) needs


def from_pretrained(folder: str | os.PathLike, clip_dir=None, lazy_encoders: bool = False,
                    dtype: torch.dtype | None = None, int8: bool = False) -> MatFuseModel:
    """`lazy_encoders`: the VQ encoders' weights are read from the file when something is first
    encoded (an edit), not at load: generation never needs them (97M of the official 565M).
    `dtype` (bf16, fp16): the UNet's convolution and linear weights are held in it
    (`store_autocast_weights`), converted as they are read. `int8`: the UNet's transformer linear
    layers in int8 (int8.py), each fp32 weight read alone and freed once quantized."""
    folder = Path(folder)
    for name in (CONFIG_NAME, WEIGHTS_NAME, EMPTY_PROMPT_NAME):  # a FIFO or device would be read for ever
        if os.path.lexists(folder / name) and not (folder / name).is_file():
            raise CheckpointError(f"{folder / name}: not a regular file (a folder, device or FIFO)")
    for name in (CONFIG_NAME, WEIGHTS_NAME):
        if not (folder / name).is_file():
            raise CheckpointError(f"{folder}: not a model folder (no {name})")
    try:
        config = MatFuseConfig.load(folder / CONFIG_NAME)
    except (ValueError, KeyError, TypeError, UnicodeDecodeError) as err:
        raise CheckpointError(f"{folder / CONFIG_NAME}: {err}") from None
    try:
        with torch.device("meta"):  # no random initialisation to throw away: the weights are the file's tensors
            model = MatFuseModel(config, clip_dir=clip_dir)
    except (ValueError, TypeError, KeyError, IndexError, ZeroDivisionError, RuntimeError, AttributeError) as err:
        raise CheckpointError(f"{folder / CONFIG_NAME}: describes a model that cannot be built "
                              f"({type(err).__name__}: {' '.join(str(err).split())})") from None
    weights = folder / WEIGHTS_NAME
    lower = dtype not in (None, torch.float32)
    cast = {f"unet.{name}": dtype for name in store_autocast_weights(model.unet, dtype)} if lower else {}
    if int8:  # copies, not views of the file's mapping, so that quantizing gives their memory back
        cast.update({f"unet.{name}.{p}": torch.float32 for name, linear in transformer_linears(model.unet).items()
                     for p, _ in linear.named_parameters()})
    if isinstance(model.prompts, OfflinePromptTowers) and (folder / EMPTY_PROMPT_NAME).is_file():
        empty = _read_safetensors(folder / EMPTY_PROMPT_NAME).get("features")
        if empty is None or tuple(empty.shape) != (1, config.conditions.text_embed_dim):
            raise CheckpointError(f"{folder / EMPTY_PROMPT_NAME}: not the empty prompt's features (1, "
                                  f"{config.conditions.text_embed_dim}) of this model's text tower")
        model.prompts.empty_prompt = empty.float()
    skip = ENCODER_KEYS if lazy_encoders else ()
    load_state(model, _read_safetensors(weights, skip=skip, cast=cast), source=str(weights), assign=True)
    if int8:
        quantize_linears(model.unet)
    if not lazy_encoders:
        return model.eval()
    stamp = _stamp(weights)

    def read_encoders() -> dict:
        if _stamp(weights) != stamp:
            raise CheckpointError(f"{weights}: changed since the model was loaded; load the model again")
        encoders = _read_safetensors(weights, only=ENCODER_KEYS)
        return {k.removeprefix("vq."): v for k, v in encoders.items()}
    model.vq.defer_encoders(read_encoders)
    return model.eval()


def _stamp(path: Path) -> tuple:
    info = path.stat()
    return info.st_ino, info.st_size, info.st_mtime_ns


def load_state(model: MatFuseModel, state: dict, source: str, assign: bool = False) -> None:
    """Strict load with a clear error listing missing / unexpected keys and shape mismatches.
    `assign`: the model's tensors become the state's (a model built on the meta device). Meta tensors
    in `state` stand for weights read later (lazy encoders): checked, not loaded."""
    own = model.state_dict()
    check_keys(own, state, source)
    loaded = {k: v.to(own[k].dtype) for k, v in state.items() if not v.is_meta}
    model.load_state_dict(loaded, strict=len(loaded) == len(state), assign=assign)


def check_keys(own: dict, state: dict, source: str) -> None:
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    shapes = [f"{k}: checkpoint {tuple(state[k].shape)} vs config {tuple(own[k].shape)}"
              for k in own if k in state and tuple(state[k].shape) != tuple(own[k].shape)]
    if missing or unexpected or shapes:
        parts = []
        if missing:
            parts.append(f"{len(missing)} missing keys ({_few(missing)})")
        if unexpected:
            parts.append(f"{len(unexpected)} unexpected keys ({_few(unexpected)})")
        if shapes:
            parts.append(f"{len(shapes)} shape mismatches ({_few(shapes)}): the config does not match the weights")
        raise CheckpointError(f"{source}: " + "; ".join(parts))


def _first_line(err: Exception) -> str:
    lines = str(err).strip().splitlines()
    return lines[0] if lines else "(no message)"


def _few(items: list[str], n: int = 5) -> str:
    return ", ".join(items[:n]) + (f", ... {len(items) - n} more" if len(items) > n else "")


# --- reading pickled checkpoints safely -----------------------------------------------------
class InertObject:
    """Stands in for any non-tensor object of a checkpoint; nothing of the original is run."""

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs

    def __setstate__(self, state):
        self.state = state

    def __repr__(self):
        return f"<inert {type(self).__qualname__}>"


class _InertUnpickler(pickle.Unpickler):
    """Resolves only the globals torch's weights-only loader allows; every other global becomes
    an `InertObject` subclass of the same name, so unpickling can never call real code."""

    _placeholders: dict[str, type] = {}

    def find_class(self, module: str, name: str):
        allowed = _weights_only_unpickler._get_allowed_globals()  # what torch.load(weights_only=True) takes
        full = f"{module}.{name}"
        if full in allowed:
            return allowed[full]
        if full not in self._placeholders:
            self._placeholders[full] = type(name, (InertObject,), {"__qualname__": full})
        return self._placeholders[full]


class _InertPickleModule:
    """What `torch.load(pickle_module=...)` needs of a pickle module."""
    Unpickler = _InertUnpickler
    __name__ = "matfuse_inert_pickle"

    @staticmethod
    def load(file, **kwargs):
        return _InertUnpickler(file, **kwargs).load()


def read_checkpoint(path: str | os.PathLike) -> dict:
    """The state dict of a `.ckpt` / `.pt` / `.safetensors` file, without running pickled code."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint")
    if path.suffix == ".safetensors":
        return _read_safetensors(path)
    if path.stat().st_size == 0:
        raise CheckpointError(f"{path}: empty file, not a checkpoint")
    try:
        data = torch.load(str(path), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:  # other objects beside the tensors (Lightning callbacks, hparams)
        try:
            data = torch.load(str(path), map_location="cpu", weights_only=False, pickle_module=_InertPickleModule)
        except Exception as err:
            raise CheckpointError(f"{path}: cannot read checkpoint safely: {_first_line(err)}") from None
    except Exception as err:  # a truncated file, a text file, another format
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(err).__name__}: {_first_line(err)})") from None
    state = data.get("state_dict", data) if isinstance(data, dict) else None
    if not isinstance(state, dict):
        raise CheckpointError(f"{path}: no state_dict in the checkpoint")
    odd = sorted(k for k, v in state.items() if not isinstance(v, torch.Tensor))
    if odd:
        raise CheckpointError(f"{path}: the state dict holds non-tensor entries, refused: {_few(odd)}")
    return state


# --- official Lightning checkpoint -> our model ---------------------------------------------
def diffusers_unet_config(config: UNetConfig):
    """diffusers' UNet2DConditionModel config of unet.py's layout, for its LDM converter (importing
    an official checkpoint is the one place that needs diffusers)."""
    from diffusers import UNet2DConditionModel  # the official extra: converting needs it, running does not

    attn = config.attention_levels
    with torch.device("meta"):  # only its config is needed: allocate nothing
        return UNet2DConditionModel(
            in_channels=config.in_channels, out_channels=config.out_channels,
            down_block_types=tuple("CrossAttnDownBlock2D" if a else "DownBlock2D" for a in attn),
            up_block_types=tuple("CrossAttnUpBlock2D" if a else "UpBlock2D" for a in reversed(attn)),
            block_out_channels=tuple(config.block_out_channels), layers_per_block=config.num_res_blocks,
            attention_head_dim=tuple(config.heads), cross_attention_dim=config.context_dim,
            transformer_layers_per_block=config.transformer_depth, flip_sin_to_cos=True, freq_shift=0,
            class_embed_type="timestep" if config.density_condition else None).config


def convert_official(state: dict, config: MatFuseConfig, use_ema: bool = True) -> dict:
    """Official `LatentDiffusion` state dict -> this package's `MatFuseModel` state dict."""
    # The official extra: converting needs it, running does not.
    from diffusers.loaders.single_file_utils import convert_ldm_unet_checkpoint, convert_ldm_vae_checkpoint

    state = dict(state)
    if use_ema:
        state = _with_ema_unet(state)
    model_keys = MatFuseModel(config).state_dict().keys() if config.conditions.prompt_encoder == "offline" else None
    out = {}

    # VQ: diffusers' converter handles one LDM encoder + decoder; run it once per map encoder.
    levels = len(config.vq.ch_mult)
    vae_config = {"down_block_types": ["DownEncoderBlock2D"] * levels, "up_block_types": ["UpDecoderBlock2D"] * levels}
    decoder = {"decoder." + k[len("first_stage_model.decoder."):]: v
               for k, v in state.items() if k.startswith("first_stage_model.decoder.")}
    for i in range(MAPS):
        prefix = f"first_stage_model.encoder_{i}."
        encoder = {"encoder." + k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)}
        if not encoder:
            raise CheckpointError(f"no {prefix}* keys: not a MatFuse multi-encoder checkpoint")
        converted = convert_ldm_vae_checkpoint({**encoder, **decoder}, vae_config)
        for k, v in converted.items():
            if k.startswith("encoder."):
                out[f"vq.encoders.{i}.{k[len('encoder.'):]}"] = v
            elif k.startswith("decoder.") and i == 0:
                out[f"vq.{k}"] = v
        for kind in ("weight", "bias"):
            out[f"vq.quant_convs.{i}.{kind}"] = state[f"first_stage_model.quant_conv_{i}.{kind}"]
        out[f"vq.codebooks.{i}.embedding.weight"] = state[f"first_stage_model.quantize_{i}.embedding.weight"]
    for kind in ("weight", "bias"):
        out[f"vq.post_quant_conv.{kind}"] = state[f"first_stage_model.post_quant_conv.{kind}"]

    # UNet: diffusers' own LDM converter, to the layout unet.py keeps.
    for k, v in convert_ldm_unet_checkpoint(state, diffusers_unet_config(config.unet)).items():
        out[f"unet.{k}"] = v

    for k, v in state.items():
        for ours, theirs in (("palette_encoder.", "cond_stage_model.palette_encoder."),
                             ("sketch_encoder.", "cond_stage_model.sketch_encoder.")):
            if k.startswith(theirs):
                out[ours + k[len(theirs):]] = v
    out["alphas_cumprod"] = state["alphas_cumprod"]

    if model_keys is not None:  # offline towers are ours: keep a fresh init for what the checkpoint lacks
        fresh = MatFuseModel(config).state_dict()
        for k in model_keys:
            if k.startswith("prompts.") and k not in out:
                out[k] = fresh[k]
    _check_consumed(state, out)
    return out


def _with_ema_unet(state: dict) -> dict:
    """Replace the UNet weights by their EMA copies when the checkpoint holds them."""
    ema = {k: v for k, v in state.items() if k.startswith("model_ema.") and k not in
           ("model_ema.decay", "model_ema.num_updates")}
    if not ema:
        return state
    unet_keys = [k for k in state if k.startswith("model.diffusion_model.")]
    flat = {k: "model_ema." + "".join(k.split(".")[1:]) for k in unet_keys}
    lacking = [k for k, e in flat.items() if e not in ema]
    if lacking:
        raise CheckpointError(f"the checkpoint's EMA weights lack {len(lacking)} UNet keys ({_few(lacking)}); "
                              f"convert with the raw weights instead")
    return {**state, **{k: ema[e] for k, e in flat.items()}}


def _check_consumed(state: dict, out: dict) -> None:
    """Every official key must be used, known to be training-only, or a frozen hub tower."""
    consumed_prefixes = ("first_stage_model.", "model.diffusion_model.", "cond_stage_model.palette_encoder.",
                         "cond_stage_model.sketch_encoder.")
    schedule = {"betas", "alphas_cumprod", "alphas_cumprod_prev", "sqrt_alphas_cumprod",
                "sqrt_one_minus_alphas_cumprod", "log_one_minus_alphas_cumprod", "sqrt_recip_alphas_cumprod",
                "sqrt_recipm1_alphas_cumprod", "posterior_variance", "posterior_log_variance_clipped",
                "posterior_mean_coef1", "posterior_mean_coef2", "logvar", "scale_factor"}
    extra = sorted(k for k in state if not k.startswith(consumed_prefixes + _FROZEN_PREFIXES + _TRAINING_ONLY_PREFIXES)
                   and k not in schedule)
    if extra:
        raise CheckpointError(f"{len(extra)} unexpected keys in the official checkpoint ({_few(extra)})")


def load_official_config(path: str | os.PathLike | None) -> MatFuseConfig:
    """The official repository's YAML (or the same structure as JSON); None: the `official` preset."""
    if path is None:
        return official()
    try:
        text = Path(path).read_text()
        data = yaml.safe_load(text) if Path(path).suffix in (".yaml", ".yml") else json.loads(text)
    except Exception as err:  # missing, unreadable, not YAML / JSON
        raise CheckpointError(f"{path}: cannot read the config ({type(err).__name__}: {_first_line(err)})") from None
    try:
        return from_official(data)
    except (KeyError, TypeError, AttributeError) as err:
        raise CheckpointError(f"{path}: not an official MatFuse config (missing {err})") from None


def convert_official_checkpoint(ckpt: str | os.PathLike, config: MatFuseConfig, out_dir: str | os.PathLike,
                                use_ema: bool = True) -> Path:
    if importlib.util.find_spec("diffusers") is None:
        raise CheckpointError(f"{ckpt}: converting an official checkpoint takes diffusers' LDM converter, which is "
                              "not installed (pip install 'matfuse-usd[official]')")
    converted = convert_official(read_checkpoint(ckpt), config, use_ema)
    with torch.device("meta"):  # check keys and shapes before allocating a full-size model
        check_keys(MatFuseModel(config).state_dict(), converted, str(ckpt))
    model = MatFuseModel(config)
    load_state(model, converted, source=str(ckpt))
    return save_pretrained(model, out_dir)
