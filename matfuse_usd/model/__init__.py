"""The MatFuse model: VQ compression, conditions, diffusion UNet, sampling. Never imports pxr."""
