"""Where the VQ's decoded relief comes from: the material's own normal map, or the other maps.

The four maps are encoded separately but decoded together, so a decoder can learn to draw the
relief from the diffuse's brightness when its training data ties the two (bright = raised).
Per material this prints the correlation between the height integrated from the true normal map
and from the decoded one, when the VQ sees the real maps and when the diffuse and roughness are
replaced by their mean colour (so only the normal latent can carry the relief). A large gap
means the decoder overrides the normal latent. Last, the height/brightness correlation of
held-out procedural materials: what the training data teaches.

    python benchmarks/vq_relief.py RUN_OR_MODEL [--real ../shared/fixtures/real-materials] [--count 26]
"""

import numpy as np
from vq_arguments import parse_vq_arguments

from matfuse_lab.data.procedural import generate
from matfuse_lab.evaluate import HELD_OUT_SEED, round_trip, real_materials
from matfuse_usd.textures import find_map_files, read_maps


def height(normal: np.ndarray) -> np.ndarray:
    """(H, W, 3) OpenGL tangent-space normal map in [0,1] -> (H, W) height, zero mean, by
    Frankot & Chellappa 1988 ("A method for enforcing integrability in shape from shading"):
    the least-squares surface of the gradients, solved in the Fourier domain (maps tile)."""
    n = normal * 2 - 1
    nz = np.maximum(n[..., 2], 0.2)
    dx, dy = -n[..., 0] / nz, n[..., 1] / nz  # +Y up while image rows go down
    u = 2j * np.pi * np.fft.fftfreq(n.shape[1])[None]
    v = 2j * np.pi * np.fft.fftfreq(n.shape[0])[:, None]
    denom = np.abs(u) ** 2 + np.abs(v) ** 2
    denom[0, 0] = 1
    h = np.fft.ifft2((np.conj(u) * np.fft.fft2(dx) + np.conj(v) * np.fft.fft2(dy)) / denom).real
    return h - h.mean()


def corr(a: np.ndarray, b: np.ndarray) -> float:
    a, b = a - a.mean(), b - b.mean()
    return float((a * b).mean() / np.sqrt((a * a).mean() * (b * b).mean() + 1e-12))


def flat(image: np.ndarray) -> np.ndarray:
    return np.broadcast_to(image.mean(axis=(0, 1), keepdims=True), image.shape).copy()


args, vq = parse_vq_arguments(__doc__)
own, alone = [], []
for folder in real_materials(args.real):
    maps = read_maps(find_map_files(folder))
    truth = height(maps.normal)
    own.append(corr(truth, height(round_trip(vq, maps).normal)))
    only_normal = maps.replace(diffuse=flat(maps.diffuse), roughness=flat(maps.roughness))
    alone.append(corr(truth, height(round_trip(vq, only_normal).normal)))
    print(f"{folder.name:20s} relief r: own maps {own[-1]:+.3f}, diffuse and roughness flat {alone[-1]:+.3f}; "
          f"true height vs brightness r {corr(truth, maps.diffuse.mean(-1)):+.3f}")
print(f"mean relief r: own maps {np.mean(own):+.3f}, diffuse and roughness flat {np.mean(alone):+.3f}")
taught = [corr(height(m.normal), m.diffuse.mean(-1))
          for m in (generate(s, 256).maps for s in range(HELD_OUT_SEED, HELD_OUT_SEED + args.count))]
print(f"procedural height vs brightness r: mean {np.mean(taught):+.3f} (min {np.min(taught):+.3f}, "
      f"max {np.max(taught):+.3f}) over {args.count} held-out materials")
