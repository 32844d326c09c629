#!/usr/bin/env bash
# Fine-tune the shipped model's VQ and then its UNet on real scans mixed with procedural materials,
# on one GPU, within a wall-clock budget, and deliver the weights as at most 8 files of at most 16 MB.
#
#   bash examples/train_real_on_gpu.sh OUT_DIR [MINUTES] [REAL_FOLDER]
#
# OUT_DIR/vq       the VQ run (state.pt, losses.csv): every part trains (encoders, codebooks, decoder);
#                  metals (a scan's by its metalness map, any item's by its specular level) under
#                  random colour gains and the specular's block colour in the loss (on CPU this brought
#                  flat metals' colours closer; a held-out textured coloured metal still comes back grey)
#                  (judge that with HOLD_OUT=1/4 and `python benchmarks/vq_metal_hues.py default OUT_DIR/vq`)
# OUT_DIR/ldm      the UNet run on the new VQ's latents (encoded once, flipped copies too)
# OUT_DIR/model    the model folder
# OUT_DIR/deliver  what to bring back: config.json, empty_prompt.safetensors, model.safetensors in
#                  15 MB parts (join them with `cat model.safetensors.part-* > model.safetensors`),
#                  the two loss logs
#
# MINUTES (default 9) counts from this script's start: the VQ takes VQ_SHARE of it (default 0.35), the
# UNet what is left less RESERVE minutes (default 1) for its export and the delivery; the UNet's
# minutes include its one-off encoding of the training items. Each stage cools its learning
# rate down over its last 30 % (every shipped round gained from ending on a cool-down). The same
# command resumes an interrupted stage (a finished VQ stage is kept).
#
# Settings by environment: DEVICE (cuda; cpu checks the script anywhere), INIT (the model to start
# from, default the shipped one), CONFIG (its preset, default small), SEEDS (procedural seeds, default
# 0:2000), REAL_SHARE (share of real crops, default 0.5), HOLD_OUT (K/N: leave out a fold of the scans
# to judge the run by; empty for a model meant to ship), VQ_BATCH, VQ_CROP, LDM_BATCH, SIZE (256),
# BF16 (1 on a GPU).
set -euo pipefail
out=${1:?usage: train_real_on_gpu.sh OUT_DIR [MINUTES] [REAL_FOLDER]}
minutes=${2:-9}
real=${3:-../shared/fixtures/real-pbr}
device=${DEVICE:-cuda}
init=${INIT:-matfuse_usd/weights/default}
config=${CONFIG:-small}
seeds=${SEEDS:-0:2000}
size=${SIZE:-256}
bf16=$([ "${BF16:-$([ "$device" = cuda ] && echo 1 || echo 0)}" = 1 ] && echo --bf16 || true)
holdout=${HOLD_OUT:+--hold-out $HOLD_OUT}
start=$(date +%s)
left() { awk "BEGIN { print $minutes - ($(date +%s) - $start) / 60 }"; }
share() { awk "BEGIN { m = $1; print (m > 0 ? m : 0.01) }"; }

common=(--device "$device" --config "$config" --train-seeds "$seeds" --size "$size" --real "$real"
        --real-share "${REAL_SHARE:-0.5}" $holdout $bf16 --steps 1000000 --warmup 100 --log-every 50
        --save-every 500)

vq_minutes=$(share "$(awk "BEGIN { print $minutes * ${VQ_SHARE:-0.35} }")")
if [ ! -f "$out/vq/.done" ]; then
    python -m matfuse_lab train vq --out "$out/vq" --init "$init" --train all "${common[@]}" \
        --minutes "$vq_minutes" --cooldown-minutes "$(awk "BEGIN { print $vq_minutes * 0.3 }")" \
        --batch "${VQ_BATCH:-64}" --crop "${VQ_CROP:-128}" --lr 2e-4 --disc-start 1000000000 \
        --restart-every 50 --colour-weight 2 --mix-maps 0.5 --metal-tints 0.75 --specular-colour-weight 2 \
        --specular-tints 0.5
    touch "$out/vq/.done"
fi

ldm_minutes=$(share "$(awk "BEGIN { print $(left) - ${RESERVE:-1} }")")
python -m matfuse_lab train ldm --vq "$out/vq" --init "$init" --out "$out/ldm" --model-out "$out/model" \
    "${common[@]}" --fp16-weights --minutes "$ldm_minutes" \
    --cooldown-minutes "$(awk "BEGIN { print $ldm_minutes * 0.3 }")" --flip-copies --batch "${LDM_BATCH:-64}" \
    --lr 2e-4 --prediction v_prediction --tileable --ema 0.999

rm -rf "$out/deliver" && mkdir -p "$out/deliver"
cp "$out/model/config.json" "$out/model/empty_prompt.safetensors" "$out/deliver/"
cp "$out/vq/losses.csv" "$out/deliver/vq_losses.csv"
cp "$out/ldm/losses.csv" "$out/deliver/ldm_losses.csv"
split -b 15M "$out/model/model.safetensors" "$out/deliver/model.safetensors.part-"
ls -l "$out/deliver"
