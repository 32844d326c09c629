#!/bin/bash
# The last job of a Slurm batch (see slurm_batch.sh): merges the SHARDS shard reports into
# OUT/report.json, one line per scene; exits 1 when any scene failed or a shard left no report.
#SBATCH --job-name=matfuse-merge
set -euo pipefail
: "${OUT:?set OUT to the output root}" "${SHARDS:?set SHARDS to the array size}"
reports=()
for ((i = 0; i < SHARDS; i++)); do reports+=("$OUT/.reports/shard-$i.json"); done
exec "${MATFUSE_USD:-matfuse-usd}" batch-report merge "${reports[@]}" --out "$OUT/report.json"
