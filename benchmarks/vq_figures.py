"""The VQ round-trip figures of a training run (its state.pt) or a model folder, on a folder of real
materials and on held-out procedural materials of the current generator (seeds from 1,000,000):
per map the VQ's RMSE beside the mean-colour floor and a 2 px blur. For following a VQ run
between its checkpoints, before its latents are worth re-encoding.

    python benchmarks/vq_figures.py RUN_OR_MODEL [--real ../shared/fixtures/real-materials] [--count 26]
"""

import json

from vq_arguments import parse_vq_arguments

from matfuse_lab.evaluate import evaluate_vq, real_materials, vq_figures
from matfuse_usd.textures import find_map_files, read_maps

args, vq = parse_vq_arguments(__doc__)
report = {"real": vq_figures(vq, [read_maps(find_map_files(p)) for p in real_materials(args.real)]),
          "procedural": evaluate_vq(vq, count=args.count)}
for part, figures in report.items():
    print(part, "  ".join(f"{m} {figures[m]['vq']:.4f} (floor {figures[m]['mean_colour']:.4f}, 2px {figures[m]['blur_2px']:.4f})"
                          for m in ("diffuse", "normal", "roughness", "specular")), f"render {figures['render']:.4f}")
print(json.dumps(report))
