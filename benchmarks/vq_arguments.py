"""The command line the VQ benchmarks share: a VQ run or model folder, a folder of real materials
and a count of held-out procedural materials."""

import argparse

import torch

from matfuse_lab.train.common import read_config
from matfuse_lab.train.ldm import load_vq_model


def parse_vq_arguments(description: str):
    """-> (arguments, the VQ of the given run's state.pt or model folder, in eval mode)."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("vq", help="VQ run folder (state.pt) or model folder")
    parser.add_argument("--real", default="../shared/fixtures/real-materials")
    parser.add_argument("--count", type=int, default=26, help="held-out procedural materials")
    args = parser.parse_args()
    torch.set_grad_enabled(False)
    return args, load_vq_model(args.vq, read_config(args.vq)).eval().vq
