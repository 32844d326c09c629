"""`python -m matfuse_lab train ldm`: the conditioned latent diffusion model on a frozen VQ.

Latents, text features, sketches, palettes and image prompts are computed once and cached in
RUN/latents.pt. Condition dropout as the paper: per sample 10 % drop all, 10 % keep all, else
each condition dropped with p = 0.5. AdamW with linear warm-up; an EMA of the trained weights
is what the finished model folder holds. Options the paper does not have: `--prediction
v_prediction` (the UNet learns the velocity, not the noise), `--high-noise-weight` (see
`loss_weights`), `--tileable` (the UNet trained with the wrap-around padding that tileable
sampling uses), `--family-weights` (some procedural families drawn more often than the rest) and
`--short-captions` (captions sometimes cut to the noun, or the colour and noun, as users prompt).
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import hashlib
import shutil
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn
from torch.nn.parallel import DistributedDataParallel as DDP

from matfuse_usd.model.checkpoint import from_pretrained, save_pretrained
from matfuse_usd.model.config import MatFuseConfig
from matfuse_usd.model.matfuse import MatFuseModel, circular_padding
from .vq import load_model_config
from matfuse_usd.errors import UsageError
from .config import LDMTrainConfig, parse_densities, parse_family_weights
from .common import (Deadline, LossLog, cleanup_distributed, load_state, lr_at, read_vq, save_state,
                     setup_distributed, sync_buffers, warm_start)
from .data import build_dataset, loader_workers, materials, parse_seeds
from ..data.datasets import ProceduralCropsDataset
from ..data.procedural import WORDINGS, caption_wordings

CONDITIONS = ("image", "text", "palette", "sketch")


class Denoiser(nn.Module):
    """The trained part of MatFuse, as one module for DDP: conditions -> context, then the UNet."""

    def __init__(self, model: MatFuseModel):
        super().__init__()
        self.model = model

    def forward(self, x_t, t, sketch, image, text_feats, palette, density):
        m = self.model
        context = m.context(m.prompts.encode_image(image), m.prompts.text_proj(text_feats), palette)
        return m.denoise(x_t, t, m.sketch_encoder(sketch), context, density)


def read_model(path: str | Path) -> tuple[dict, float]:
    """(full model state, latent scale factor) of an LDM run folder (its EMA weights) or a model folder."""
    path = Path(path)
    if (path / "state.pt").is_file():
        state = load_state(path / "state.pt")
        return state["ema"], MatFuseConfig.from_dict(state["config"]).schedule.scale_factor
    model = from_pretrained(path)
    return model.state_dict(), model.config.schedule.scale_factor


def load_vq_model(path: str | Path, config: MatFuseConfig) -> MatFuseModel:
    """A new model of `config` whose VQ (weights and sizes) comes from a VQ run folder or a model folder."""
    vq_config, vq_state = read_vq(path)
    model = MatFuseModel(dataclasses.replace(config, vq=vq_config))
    model.vq.load_state_dict(vq_state)
    return model


def vq_fingerprint(vq_state: dict) -> str:
    """Names the VQ that encoded a latent cache (a hash of its weights), so a run never trains on
    latents of another VQ."""
    digest = hashlib.sha256()
    for name, tensor in sorted(vq_state.items()):
        digest.update(name.encode())
        # + 0.0 turns -0.0 into 0.0: an EMA of frozen weights flips the sign of zeros, not the VQ.
        digest.update((tensor.detach().float().cpu() + 0.0).numpy().tobytes())
    return digest.hexdigest()[:16]


PART_ITEMS = 250  # dataset items per saved part of an encoding in progress (a few minutes on 2 CPU cores)


@torch.no_grad()
def precompute(model: MatFuseModel, dataset, flip_copies: bool, device, autocast=contextlib.nullcontext,
               workers: int = 0, parts: Path | None = None) -> dict:
    """Everything the UNet's training needs, computed once (the latents unscaled: see scale_factor).
    With `parts` (a folder), every PART_ITEMS dataset items are saved there as they are encoded, and
    an encoding started again goes on after the last part saved; the caller removes them once the
    whole cache is saved."""
    done = [load_state(f) for f in sorted(parts.glob("part-*.pt"))] if parts and parts.is_dir() else []
    size = model.config.conditions.image_size
    # A GPU encodes batches far faster than one material at a time; on CPU one 256^2 material at a
    # time in channels-last is 3x faster than batches of 16 (0.35 s against 1.05 s a material on 2 cores).
    on_gpu = torch.device(device).type == "cuda"
    batch = 16 if on_gpu else 1
    memory_format = torch.contiguous_format if on_gpu else torch.channels_last
    model.vq.to(memory_format=memory_format)
    columns = ("latents", "sketches", "images", "palettes", "captions", "densities", "families")
    part, pending = {key: [] for key in columns} | {"items": 0}, []

    def flush():
        if pending:
            with autocast():
                maps = torch.stack(pending).to(device).contiguous(memory_format=memory_format)
                part["latents"].extend(model.vq.encode(maps).float().cpu())
            pending.clear()

    for item in materials(dataset, workers, start=sum(p["items"] for p in done)):
        variants = [item]
        if flip_copies:
            flipped = {**item, "maps": item["maps"].flip(-1).clone(), "sketch": item["sketch"].flip(-1),
                       "image": item["image"].flip(-1)}
            flipped["maps"][3] = -flipped["maps"][3]  # a mirrored surface's normals point the other way in x
            variants.append(flipped)
        for v in variants:
            pending.append(v["maps"])
            part["sketches"].append(v["sketch"] > 0.5)
            part["images"].append(F.interpolate(v["image"][None], size=(size, size), mode="bilinear",
                                                antialias=True)[0])
            part["palettes"].append(v["palette"])
            part["captions"].append(v["caption"])
            part["densities"].append(float(v.get("density", 1.0)))
            part["families"].append(v.get("family", ""))  # a folder dataset's materials have none
        part["items"] += 1
        if len(pending) >= batch:
            flush()
        if parts and part["items"] == PART_ITEMS:
            flush()
            save_state(parts / f"part-{len(done):05d}.pt", part)
            done.append(part)
            part = {key: [] for key in columns} | {"items": 0}
    flush()
    model.vq.to(memory_format=torch.contiguous_format)
    whole = {key: [x for p in [*done, part] for x in p[key]] for key in columns}
    text = model.prompts.sentence_embeddings(whole["captions"] + [""])
    return {"latents": torch.stack(whole["latents"]), "sketches": torch.stack(whole["sketches"]),
            "images": torch.stack(whole["images"]), "palettes": torch.stack(whole["palettes"]),
            "text": text[:-1].float(), "null_text": text[-1].float(),
            "density": torch.tensor(whole["densities"], dtype=torch.float32), "families": whole["families"],
            "captions": whole["captions"]}


def with_density_crops(model: MatFuseModel, cache: dict, cfg: LDMTrainConfig, device, autocast) -> dict:
    """The cache with the --densities crops appended (encoded once, like the rest; a cache of the
    same run's density-1 materials is kept as it is)."""
    crops = {"densities": cfg.densities, "seeds": cfg.density_seeds, "crops": cfg.density_crops}
    if cache.get("density_crops", crops) != crops:
        raise UsageError(f"{cfg.out}/latents.pt holds the crops of --densities {cache['density_crops']['densities']} "
                         f"--density-seeds {cache['density_crops']['seeds']}: give the run a new --out")
    if "density_crops" in cache:
        return cache
    print(f"encoding the crops at densities {cfg.densities} once ...", flush=True)
    dataset = ProceduralCropsDataset(parse_seeds(cfg.density_seeds), parse_densities(cfg.densities),
                                     cfg.density_crops, size=cfg.size)
    extra = precompute(model, dataset, cfg.flip_copies, device, autocast, loader_workers())
    merged = {key: torch.cat([cache.get(key, torch.ones(len(cache["latents"]))), extra[key]])
              for key in ("latents", "sketches", "images", "palettes", "text", "density")}
    names = {key: cache[key] + extra[key] for key in ("families", "captions") if key in cache}
    return {**cache, **merged, **names, "density_crops": crops}


def draw_weights(cache: dict, cfg: LDMTrainConfig) -> torch.Tensor | None:
    """(N,) how often each cached material is drawn under --family-weights (None: uniformly)."""
    weights = parse_family_weights(cfg.family_weights)
    if not weights:
        return None
    if "families" not in cache:
        raise UsageError(f"{cfg.out}/latents.pt holds no family names (encoded before --family-weights "
                         f"existed): give the run a new --out")
    unknown = sorted(set(weights) - set(cache["families"]))
    if unknown:
        raise UsageError(f"--family-weights: no cached material of the families {', '.join(unknown)} "
                         f"(the data holds {', '.join(sorted(set(cache['families'])))})")
    return torch.tensor([weights.get(f, 1.0) for f in cache["families"]], dtype=torch.float64)


def wordings(caption: str) -> list[str]:
    """A procedural caption's WORDINGS wordings; a real scan's caption (its name and colours, not in
    the procedural pattern) stands for itself in each."""
    try:
        return caption_wordings(caption)
    except ValueError:  # caption_parts: "not a procedural caption"
        return [caption] * WORDINGS


def short_caption_features(model: MatFuseModel, cache: dict, cfg: LDMTrainConfig) -> torch.Tensor | None:
    """(N, WORDINGS, 384) text features of each cached caption's other wordings: its noun, its colour
    and noun, and paraphrases (`caption_wordings`), for --short-captions (None without it)."""
    if not cfg.short_captions:
        return None
    if "captions" not in cache or not all(cache.get("families", [""])):
        raise UsageError(f"{cfg.out}/latents.pt holds no captions with procedural families (encoded before "
                         f"--short-captions existed, or from a folder): give the run a new --out")
    texts = [t for c in cache["captions"] for t in wordings(c)]
    unique = sorted(set(texts))
    feats = model.prompts.sentence_embeddings(unique).float()
    row = {t: i for i, t in enumerate(unique)}
    return feats[[row[t] for t in texts]].view(len(cache["captions"]), WORDINGS, -1)


def drop_conditions(n: int, generator: torch.Generator) -> dict[str, torch.Tensor]:
    """(n,) keep-masks per condition: 10 % drop all, 10 % keep all, otherwise each kept with p 0.5."""
    r = torch.rand(n, generator=generator)
    each = torch.rand(n, len(CONDITIONS), generator=generator) < 0.5
    keep = torch.where((r < 0.1)[:, None], torch.zeros_like(each), torch.where((r < 0.2)[:, None],
                                                                               torch.ones_like(each), each))
    return {name: keep[:, i] for i, name in enumerate(CONDITIONS)}


def loss_weights(alphas_cumprod: torch.Tensor, cap: float) -> torch.Tensor:
    """(T,) weights of the per-sample noise MSE, mean 1 over t: min(1 / a_t, cap).

    1 / a_t = 1 + 1/SNR is the weight under which the noise MSE equals v-prediction's loss
    (Salimans & Ho 2022), i.e. an x0 error at high noise; capping it is min-SNR's remedy for
    its extremes (Hang et al. 2023). Why: with the plain loss (cap 1, the paper's) a small model
    learns the high-noise steps, where a material's global colour is decided, last: the default
    model trained with it (5,400 steps in all) estimated x0 at t = 900 worse than predicting zero.
    """
    w = torch.clamp(1.0 / alphas_cumprod.double(), max=max(cap, 1.0))
    return (w / w.mean()).float()


def train_ldm(cfg: LDMTrainConfig) -> torch.nn.Module:
    """Trains and returns this process's model (every rank ends with the same weights).

    One function on purpose (about 140 lines), as nanoGPT's train.py: set-up, the loop and the
    checkpoint read top to bottom, and the state they share (models, optimisers, step, generators)
    stays in one scope instead of being threaded through helpers."""
    env = setup_distributed(cfg.device)
    deadline = Deadline(cfg.minutes, env)
    run = Path(cfg.out)
    torch.manual_seed(cfg.seed)
    state = load_state(run / "state.pt")
    config = MatFuseConfig.from_dict(state["config"]) if state else load_model_config(cfg.config or "small")
    if not state:
        config.schedule.prediction_type = cfg.prediction
        config.unet.density_condition = config.unet.density_condition or bool(cfg.densities)
    if cfg.densities and not config.unet.density_condition:
        raise UsageError(f"{run}: this run's UNet has no density condition; --densities needs a new --out")
    if config.conditions.prompt_encoder != "offline":
        raise UsageError(f"train ldm trains the offline prompt towers; the {config.name} config uses "
                         f"{config.conditions.prompt_encoder!r} towers (CLIP stays frozen and is not trained here)")
    if config.schedule.prediction_type == "v_prediction" and cfg.high_noise_weight > 1:
        raise UsageError("--high-noise-weight is for epsilon prediction: v-prediction's own loss "
                         "already weights the noise error by 1 / a_t")
    model = load_vq_model(cfg.vq, config).to(env.device)
    model.vq.requires_grad_(False).eval()
    fingerprint = vq_fingerprint(model.vq.state_dict())
    autocast = (lambda: torch.autocast(env.device.type, dtype=torch.bfloat16)) if cfg.bf16 else contextlib.nullcontext
    cache_file = run / "latents.pt"
    cache = load_state(cache_file)
    if cache is not None and cache.get("vq", fingerprint) != fingerprint:  # caches before the check have none
        raise UsageError(f"{cache_file} was encoded by another VQ than --vq {cfg.vq}: give the run a new --out")
    if cache is None:
        if env.main:
            print("encoding the dataset once ...", flush=True)
        # Parts are written by the main process only; the others (DDP on GPUs) encode it all again.
        parts = run / "latents-parts" if env.main else None
        if parts and parts.is_dir() and load_state(parts / "vq.pt")["vq"] != fingerprint:
            raise UsageError(f"{parts} was encoded by another VQ than --vq {cfg.vq}: give the run a new --out")
        if parts:
            save_state(parts / "vq.pt", {"vq": fingerprint})
        cache = precompute(model, build_dataset(cfg, crop=None), cfg.flip_copies, env.device, autocast,
                           loader_workers(), parts)
        cache["vq"] = fingerprint
        if env.main:
            save_state(cache_file, cache)
            shutil.rmtree(parts)
    if cfg.densities:
        encoded = "density_crops" in cache
        cache = with_density_crops(model, cache, cfg, env.device, autocast)
        if env.main and not encoded:
            save_state(cache_file, cache)
    density = cache.get("density", torch.ones(len(cache["latents"])))
    init_weights, init_scale = read_model(cfg.init) if cfg.init and not state else ({}, None)
    if not state:
        std = float(cache["latents"].float().std())
        init_vq = {k.removeprefix("vq."): v for k, v in init_weights.items() if k.startswith("vq.")}
        if cfg.scale_factor != "auto":
            scale, why = float(cfg.scale_factor), "--scale-factor"
        elif init_vq and vq_fingerprint(init_vq) == fingerprint:
            # The --init UNet learned this VQ's latents at its own scale; 1/std of another seed range
            # would differ slightly and shift every latent it was trained on.
            scale, why = init_scale, "the --init model's, which shares this VQ"
        else:  # LDM's scale_by_std: diffuse unit-variance latents
            scale, why = 1.0 / std, "1 / std"
        model.config.schedule.scale_factor = scale
        if env.main:
            print(f"latent std {std:.4f}; scale_factor {scale:.4f} ({why})", flush=True)
    scale = model.config.schedule.scale_factor
    denoiser = Denoiser(model)
    trainable = [p for n, p in denoiser.named_parameters() if not n.startswith("model.vq.")]
    opt = torch.optim.AdamW(trainable, lr=cfg.lr, weight_decay=0.01)
    if not state and cfg.init:
        weights = {k: v for k, v in init_weights.items() if not k.startswith("vq.")}
        fresh = [k for k in warm_start(model, weights) if not k.startswith("vq.")]
        if env.main:
            print(f"initialised from {cfg.init}; {len(fresh)} tensors kept their fresh initialisation")
    ema = copy.deepcopy(model).requires_grad_(False)
    step = 0
    if state:
        model.load_state_dict(state["model"])
        ema.load_state_dict(state["ema"])
        opt.load_state_dict(state["opt"])
        step = state["step"]
        if env.main:
            print(f"resuming {run} at step {step}")
    net = DDP(denoiser) if env.world > 1 else denoiser
    alphas = model.alphas_cumprod.to(env.device)
    weights = loss_weights(model.alphas_cumprod, cfg.high_noise_weight).to(env.device)
    padding = (lambda: circular_padding(model.unet)) if cfg.tileable else contextlib.nullcontext
    losses = LossLog(run, enabled=env.main, start_step=step)
    n = len(cache["latents"])
    draw = draw_weights(cache, cfg)
    short_text = short_caption_features(model, cache, cfg)
    dev = env.device

    while step < cfg.steps:
        gen = torch.Generator().manual_seed(hash((cfg.seed, env.rank, step)) % 2 ** 62)
        idx = (torch.randint(n, (cfg.batch,), generator=gen) if draw is None
               else torch.multinomial(draw, cfg.batch, replacement=True, generator=gen))
        x0 = cache["latents"][idx].to(dev) * scale
        keep = drop_conditions(cfg.batch, gen)
        sketch = (cache["sketches"][idx].float() * keep["sketch"].view(-1, 1, 1, 1)).to(dev)
        image = (cache["images"][idx] * keep["image"].view(-1, 1, 1, 1)).to(dev)
        palette = (cache["palettes"][idx] * keep["palette"].view(-1, 1, 1)).to(dev)
        text = cache["text"][idx]
        if short_text is not None:
            shorten = torch.rand(cfg.batch, generator=gen) < cfg.short_captions
            wording = torch.randint(short_text.shape[1], (cfg.batch,), generator=gen)
            text = torch.where(shorten[:, None], short_text[idx, wording], text)
        text = torch.where(keep["text"][:, None], text, cache["null_text"][None]).to(dev)
        t = torch.randint(model.config.schedule.timesteps, (cfg.batch,), generator=gen).to(dev)
        noise = torch.randn(x0.shape, generator=gen).to(dev)
        a = alphas[t].view(-1, 1, 1, 1)
        x_t = a.sqrt() * x0 + (1 - a).sqrt() * noise
        for group in opt.param_groups:
            group["lr"] = lr_at(step, cfg, deadline.minutes_left)
        with autocast(), padding():
            out = net(x_t, t, sketch, image, text, palette, density[idx].to(dev))
        mse = ((out.float() - model.training_target(x0, noise, t)) ** 2).mean((1, 2, 3))  # (B,)
        loss = (mse * weights[t]).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(trainable, 1.0)
        opt.step()
        step += 1
        with torch.no_grad():
            decay = min(cfg.ema, (1 + step) / (10 + step))
            for e, p in zip(ema.parameters(), model.parameters()):
                e.lerp_(p, 1 - decay)
            for e, b in zip(ema.buffers(), model.buffers()):
                e.copy_(b)
        last = step == cfg.steps or deadline.passed()
        if step % cfg.log_every == 0 or last:
            logged = {"mse": mse.mean().item(), **({"weighted": loss.item()} if cfg.high_noise_weight > 1 else {})}
            losses.write(step, logged)
            if env.main:
                print(f"ldm step {step}: " + ", ".join(f"{k} {v:.4f}" for k, v in logged.items()), flush=True)
        if env.main and (step % cfg.save_every == 0 or last):
            save_state(run / "state.pt", {"model": model.state_dict(), "ema": ema.state_dict(),
                                          "opt": opt.state_dict(), "step": step, "config": model.config.to_dict()})
            losses.plot()
        if last:
            break
    if env.main and step < cfg.steps:
        print(f"stopped at step {step} of {cfg.steps}: --minutes {cfg.minutes:g} passed", flush=True)
    if env.main and cfg.model_out:
        save_pretrained(ema, cfg.model_out, dtype=torch.float16 if cfg.fp16_weights else None)
        print(f"wrote {cfg.model_out}")
    for module in (model, ema,):
        sync_buffers(module)
    del net  # before the process group goes (see cleanup_distributed)
    cleanup_distributed()
    return model
