#!/usr/bin/env bash
# Fine-tune the shipped model's UNet on one GPU for a fixed wall-clock budget and export it.
#
#   bash examples/train_on_gpu.sh OUT_DIR [MINUTES] [SEEDS]
#
# OUT_DIR/run    the run folder (state.pt, latents.pt, losses.csv): the same command resumes it
# OUT_DIR/model  the model folder, written when MINUTES have passed (counted from the start, the
#                one-off encoding of the training materials included)
#
# The learning rate decays linearly to zero over the last COOLDOWN minutes (default: 30 % of MINUTES;
# every shipped round since step 13 gained from ending on a cool-down).
#
# The recipe is the shipped model's (matfuse_lab/notes/training.md, step 9) at a GPU's batch size: v-prediction,
# wrap-around padding, bf16 autocast; the latent scale stays the shipped model's (`--scale-factor auto`
# keeps the --init model's scale when it shares the VQ). SEEDS defaults to 0:4000 procedural
# materials (held-out evaluation seeds start at 1,000,000).
set -euo pipefail
out=${1:?usage: train_on_gpu.sh OUT_DIR [MINUTES] [SEEDS]}
minutes=${2:-8}
seeds=${3:-0:4000}
device=${DEVICE:-cuda}  # DEVICE=cpu checks the command anywhere (slowly)
cooldown=${COOLDOWN:-$(awk "BEGIN { print $minutes * 0.3 }")}
python -m matfuse_lab train ldm --device "$device" --bf16 \
    --vq matfuse_usd/weights/default --init matfuse_usd/weights/default \
    --out "$out/run" --model-out "$out/model" --fp16-weights --minutes "$minutes" --cooldown-minutes "$cooldown" \
    --train-seeds "$seeds" --flip-copies --steps 1000000 --batch 64 --lr 2e-4 --warmup 100 \
    --log-every 100 --save-every 1000 --config small --prediction v_prediction --tileable --ema 0.999
