#!/bin/bash
# One task of a Slurm job array running `matfuse-usd batch`: array task I of N runs shard I/N and
# writes its report beside the others'. Submit the array, then the merge after it:
#
#   export INPUTS=/show/assets OUT=/show/materials MODEL=default BATCH_ARGS="--gltf"
#   array=$(sbatch --parsable --array=0-15 examples/farm/slurm_batch.sh)
#   sbatch --dependency=afterany:$array --export=ALL,SHARDS=16 examples/farm/slurm_merge.sh
#
# A task that is cancelled or pre-empted leaves nothing partial: requeue it (scontrol requeue J_I;
# Slurm holds it for the credential lifetime, AuthInfo cred_expire, 120 s by default, and forcing
# an earlier StartTime makes slurmd refuse it as revoked) and it finishes what is left; scenes
# already up to date report SKIP. A scene that fails makes its task
# exit 1 (Slurm marks it FAILED) after the shard's other scenes are written. The model uses the
# task's CPUs (--cpus-per-task, 1 if not given), not every core of the node it shares.
#SBATCH --job-name=matfuse-batch
#SBATCH --requeue
#SBATCH --open-mode=append
set -euo pipefail
: "${INPUTS:?set INPUTS to the scene library}" "${OUT:?set OUT to the output root}"
exec "${MATFUSE_USD:-matfuse-usd}" batch "$INPUTS" --out "$OUT" --model "${MODEL:-default}" \
    --shard "${SLURM_ARRAY_TASK_ID}/${SLURM_ARRAY_TASK_COUNT}" --threads "${SLURM_CPUS_PER_TASK:-1}" \
    --report "$OUT/.reports/shard-${SLURM_ARRAY_TASK_ID}.json" ${BATCH_ARGS:-}
