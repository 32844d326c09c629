"""`python -m matfuse_lab train vq`: the multi-encoder VQ-GAN.

`--mix-maps P` recombines the maps of a batch across materials (see `data.mix_maps`);
`--specular-tints P` gives metals other colours (`data.tint_speculars`), of `--specular-tint-hues`.

Loss: per-map L1 + codebook/commitment + rendering MSE (+ --colour-weight x block colour L1 of
the diffuse, + --specular-colour-weight x that of the specular) (+ hinge PatchGAN after
--disc-start, + VGG perceptual when --perceptual-weights is given). Unused codebook rows are re-seeded from encoder outputs every --restart-every steps.
Resumes from RUN/state.pt.

`--train decoder` freezes the encoders, 1x1 convolutions and codebooks and trains the decoder
alone (as Stable Diffusion's fine-tuned VAE decoders were made): the latent space stays the same,
so the diffusion model of the --init model folder still applies, and --model-out writes that model
with the new decoder. `--encoder-lr S` is a middle way: everything trains, the latent side at
S x the rate, so the latents move less from the --init model's than the decoder does.
"""

from __future__ import annotations

import contextlib
import logging
from pathlib import Path

import torch
import torch.distributed as dist
from torch.nn.parallel import DistributedDataParallel as DDP
from torch.utils.data import DataLoader, DistributedSampler

from matfuse_usd.errors import UsageError
from matfuse_usd.model.config import MatFuseConfig, VQConfig
from matfuse_usd.model.vq import MultiEncoderVQ
from .common import (Deadline, LossLog, cleanup_distributed, load_state, lr_at, read_config, read_vq, save_state,
                     setup_distributed, sync_buffers, warm_start)
from .config import VQTrainConfig
from .data import (any_hues, build_dataset, collate_maps, fill_caches, loader_workers, measured_hues, mix_maps,
                   tint_speculars)
from .losses import PatchDiscriminator, VGGPerceptual, colour_l1, hinge_d_loss, per_map_l1, rendering_loss

log = logging.getLogger(__name__)


def train_vq(cfg: VQTrainConfig) -> torch.nn.Module:
    """Trains and returns this process's model (every rank ends with the same weights).

    One function on purpose (about 140 lines), as nanoGPT's train.py: set-up, the loop and the
    checkpoint read top to bottom, and the state they share (models, optimisers, step, generators)
    stays in one scope instead of being threaded through helpers."""
    env = setup_distributed(cfg.device)
    deadline = Deadline(cfg.minutes, env)
    run = Path(cfg.out)
    torch.manual_seed(cfg.seed)
    state = load_state(run / "state.pt")
    if state:
        config = MatFuseConfig.from_dict(state["config"])
    elif cfg.config or not cfg.init:
        config = load_model_config(cfg.config or "small")
    else:  # a fine-tune keeps the --init model's shapes (its codebook size above all)
        config = read_config(cfg.init)
    vq = MultiEncoderVQ(config.vq).to(env.device)
    disc = PatchDiscriminator().to(env.device)
    opt_d = torch.optim.AdamW(disc.parameters(), lr=cfg.lr, betas=(0.5, 0.9), weight_decay=0.0)
    step = 0
    if state:
        vq.load_state_dict(state["vq"])
        disc.load_state_dict(state["disc"])
        opt_d.load_state_dict(state["opt_d"])
        step = state["step"]
        if env.main:
            print(f"resuming {run} at step {step}")
    fresh = []
    if not state and cfg.init:
        fresh = warm_start(vq, read_vq(cfg.init)[1])
        if env.main:
            print(f"initialised from {cfg.init}; {len(fresh)} tensors kept their fresh initialisation")
    part = state.get("train", "all") if state else cfg.train
    if part == "decoder" and not (state or cfg.init):
        raise UsageError("train vq --train decoder needs --init: a fresh encoder has no latent space to keep")
    if cfg.model_out and (part != "decoder" or not cfg.init or not (Path(cfg.init) / "config.json").is_file()):
        raise UsageError("train vq --model-out needs --train decoder and --init MODEL_FOLDER: a retrained "
                         "encoder changes the latents the model's diffusion UNet was trained on")
    if part == "decoder":
        for frozen in (vq.encoders, vq.quant_convs, vq.codebooks):
            frozen.requires_grad_(False)
    encoder_lr = state.get("encoder_lr", 1.0) if state else cfg.encoder_lr  # a resumed run keeps its groups
    opt = torch.optim.AdamW(_param_groups(vq, encoder_lr), lr=cfg.lr, betas=(0.5, 0.9), weight_decay=0.0)
    if state:
        opt.load_state_dict(state["opt"])
    restart_every = cfg.restart_every if part == "all" else 0  # frozen codebooks keep their codes
    for codebook in vq.codebooks:
        codebook.legacy = cfg.legacy_commitment
    # Codebooks not taken from --init (a fresh run, or a new codebook size) are seeded from the first
    # batch's encoder outputs: codes spread over what the encoder outputs, not a tiny ball at 0.
    fresh_codebooks = [i for i in range(len(vq.codebooks))
                       if not state and (not cfg.init or f"codebooks.{i}.embedding.weight" in fresh)]
    vq_ddp = DDP(vq) if env.world > 1 else vq
    disc_ddp = DDP(disc) if env.world > 1 else disc
    perceptual = VGGPerceptual(cfg.perceptual_weights).to(env.device) if cfg.perceptual_weights else None

    dataset = build_dataset(cfg, crop=cfg.crop, conditions=False)
    workers = loader_workers()
    fill_caches(dataset, workers)
    sampler = DistributedSampler(dataset, env.world, env.rank, seed=cfg.seed) if env.world > 1 else None
    # Workers fork anew each epoch (not persistent), so they see its set_epoch and the filled caches.
    loader = DataLoader(dataset, batch_size=cfg.batch, sampler=sampler, shuffle=sampler is None,
                        drop_last=True, collate_fn=collate_maps, num_workers=workers,
                        generator=torch.Generator().manual_seed(cfg.seed + step))
    losses = LossLog(run, enabled=env.main, start_step=step)
    render_gen = torch.Generator().manual_seed(cfg.seed * 7919 + env.rank + step)
    mix_gen = torch.Generator().manual_seed(cfg.seed * 104729 + env.rank + step)
    tint_gen = torch.Generator().manual_seed(cfg.seed * 15485863 + env.rank + step)
    tint_hues = {"gain": None, "measured": measured_hues, "any": any_hues}[cfg.specular_tint_hues]
    usage = torch.zeros(4, config.vq.n_embed, dtype=torch.long)
    autocast = (lambda: torch.autocast(env.device.type, dtype=torch.bfloat16)) if cfg.bf16 else contextlib.nullcontext

    epoch = step // max(len(loader), 1)
    last = step >= cfg.steps  # a resumed run already at --steps only exports
    while not last:
        if sampler is not None:
            sampler.set_epoch(epoch)
        dataset.set_epoch(epoch)
        for batch in loader:
            maps = batch["maps"]
            if cfg.specular_tints:
                maps = tint_speculars(maps, cfg.specular_tints, tint_gen, hues=tint_hues)
            maps = maps.to(env.device)
            if cfg.mix_maps:
                maps = mix_maps(maps, cfg.mix_maps, mix_gen)
            if fresh_codebooks:  # the others keep their --init codes
                unseeded = torch.ones_like(usage)
                unseeded[fresh_codebooks] = 0
                _restart_dead_codes(vq, maps, unseeded, env)
                fresh_codebooks = []
            for group in opt.param_groups:
                group["lr"] = lr_at(step, cfg, deadline.minutes_left) * group.get("lr_scale", 1.0)
            with autocast():
                recon, codebook_loss, indices = vq_ddp(maps)
            recon = recon.float()
            l1 = per_map_l1(recon, maps)
            rend = rendering_loss(recon, maps, render_gen)
            loss = l1 + codebook_loss.float() + cfg.render_weight * rend
            terms = {"l1": l1.item(), "codebook": codebook_loss.item(), "render": rend.item()}
            if cfg.colour_weight:
                colour = colour_l1(recon, maps)
                loss = loss + cfg.colour_weight * colour
                terms["colour"] = colour.item()
            if cfg.specular_colour_weight:
                specular_colour = colour_l1(recon, maps, map_index=3)
                loss = loss + cfg.specular_colour_weight * specular_colour
                terms["specular_colour"] = specular_colour.item()
            if perceptual is not None:
                p = perceptual(recon, maps)
                loss = loss + cfg.perceptual_weight * p
                terms["perceptual"] = p.item()
            gan_on = step >= cfg.disc_start
            if gan_on:  # the local (synced) discriminator, frozen: this term trains the VQ only
                disc.requires_grad_(False)
                g_adv = -disc(recon).mean()
                disc.requires_grad_(True)
                loss = loss + cfg.disc_weight * g_adv
                terms["g_adv"] = g_adv.item()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            if gan_on:
                logits = disc_ddp(torch.cat([maps, recon.detach()]))  # one forward per backward under DDP
                d_loss = hinge_d_loss(*logits.chunk(2))
                opt_d.zero_grad(set_to_none=True)
                d_loss.backward()
                opt_d.step()
                terms["d"] = d_loss.item()
            for i in range(4):
                usage[i] += torch.bincount(indices[i].cpu(), minlength=config.vq.n_embed)
            step += 1
            if restart_every and step % restart_every == 0:
                _restart_dead_codes(vq, maps, usage, env)
                usage.zero_()
            last = step >= cfg.steps or deadline.passed()
            if step % cfg.log_every == 0 or last:
                terms["total"] = loss.item()
                losses.write(step, terms)
                if env.main:
                    print(f"vq step {step}: " + " ".join(f"{k} {v:.4f}" for k, v in terms.items()), flush=True)
            if env.main and (step % cfg.save_every == 0 or last):
                save_state(run / "state.pt", {"vq": vq.state_dict(), "disc": disc.state_dict(), "opt": opt.state_dict(),
                                              "opt_d": opt_d.state_dict(), "step": step, "config": config.to_dict(),
                                              "train": part, "encoder_lr": encoder_lr})
                losses.plot()
            if last:
                break
        epoch += 1
    if env.main and step < cfg.steps:
        print(f"stopped at step {step} of {cfg.steps}: --minutes {cfg.minutes:g} passed", flush=True)
    for module in (vq, disc,):
        sync_buffers(module)
    del vq_ddp, disc_ddp  # before the process group goes (see cleanup_distributed)
    cleanup_distributed()
    if env.main and cfg.model_out:
        _write_model(vq, cfg)
    return vq


def _param_groups(vq: MultiEncoderVQ, encoder_lr: float) -> list[dict]:
    """The trainable parameters, the latent side (encoders, 1x1 convolutions, codebooks) at
    `encoder_lr` x the rate where that is not 1: a slow latent side keeps the latents near an --init
    model's, whose diffusion UNet learned to read them."""
    latent_side = [p for m in (vq.encoders, vq.quant_convs, vq.codebooks) for p in m.parameters()]
    ids = {id(p) for p in latent_side}
    rest = [p for p in vq.parameters() if id(p) not in ids]
    if encoder_lr == 1.0:
        groups = [{"params": [p for p in vq.parameters() if p.requires_grad], "lr_scale": 1.0}]
    else:
        groups = [{"params": [p for p in rest if p.requires_grad], "lr_scale": 1.0},
                  {"params": [p for p in latent_side if p.requires_grad], "lr_scale": encoder_lr}]
    return [g for g in groups if g["params"]]  # --train decoder: the latent side is frozen


def _write_model(vq: MultiEncoderVQ, cfg: VQTrainConfig) -> None:
    """The --init model folder with this run's VQ (valid because only the decoder trained)."""
    from matfuse_usd.model.checkpoint import from_pretrained, save_pretrained
    model = from_pretrained(cfg.init)
    model.vq.load_state_dict(vq.state_dict())
    save_pretrained(model, cfg.model_out, dtype=torch.float16 if cfg.fp16_weights else None)
    print(f"wrote {cfg.model_out}")


@torch.no_grad()
def _restart_dead_codes(vq: MultiEncoderVQ, maps: torch.Tensor, usage: torch.Tensor, env) -> int:
    """Re-seed never-used codebook rows with encoder outputs of the current batch (rank 0's, broadcast)."""
    h = vq.pre_quant(maps).float()
    restarted = 0
    for i, (part, codebook) in enumerate(zip(vq.config.latent_slices, vq.codebooks)):
        dead = (usage[i] == 0).nonzero().flatten()
        if len(dead) and env.main:
            z = h[:, part].permute(0, 2, 3, 1).flatten(0, 2)
            pick = z[torch.randint(len(z), (len(dead),))]
            codebook.embedding.weight[dead.to(pick.device)] = pick + 0.01 * torch.randn_like(pick)
            restarted += len(dead)
        if env.world > 1:
            dist.broadcast(codebook.embedding.weight.data, 0)
    return restarted


def load_model_config(name_or_path: str) -> MatFuseConfig:
    from matfuse_usd.model.config import PRESETS
    if name_or_path in PRESETS:
        return PRESETS[name_or_path]()
    return MatFuseConfig.load(name_or_path)


__all__ = ["train_vq", "VQConfig"]
