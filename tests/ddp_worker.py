"""Run under torchrun by test_train.py: trains with the real trainer, then saves this rank's weights."""

import sys

from safetensors.torch import save_file

from matfuse_lab.cli import build_parser

if __name__ == "__main__":
    dump, argv = sys.argv[1], sys.argv[2:]
    args = build_parser().parse_args(argv)
    from matfuse_lab.train.config import LDMTrainConfig, VQTrainConfig
    if args.stage == "vq":
        from matfuse_lab.train.vq import train_vq as train
    else:
        from matfuse_lab.train.ldm import train_ldm as train
    model = train((VQTrainConfig if args.stage == "vq" else LDMTrainConfig).from_namespace(args))
    import os
    rank = os.environ.get("RANK", "0")
    save_file({k: v.contiguous() for k, v in model.state_dict().items()}, f"{dump}.rank{rank}.safetensors")
