"""Trainers: the VQ-GAN and the latent diffusion model, one process or many (torchrun)."""
