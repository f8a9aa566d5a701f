#!/usr/bin/env bash
# Convert a dataset with a Slurm array job: each task converts one shard of the sorted clip list.
#
#   sbatch --array=0-31 scripts/slurm_array.sh /data/amass /data/amass_g1 robot_models/unitree_g1/unitree_g1.json
#
# Reruns are safe: finished clips are skipped, and each task writes its own failures file
# (failures_shard<I>of<N>.jsonl) in the output folder.
#
# On CPU-only nodes drop --gres and ask for --cpus-per-task=4: one converter process solves on
# about 1.3 cores, so several small tasks per node convert faster than one large one.
#SBATCH --job-name=omniretarget
#SBATCH --cpus-per-task=16
#SBATCH --gres=gpu:1
#SBATCH --time=04:00:00
#SBATCH --output=logs/omniretarget_%A_%a.log
set -euo pipefail
input=${1:?input folder}
output=${2:?output folder}
profile=${3:-robot_models/unitree_g1/unitree_g1.json}
num_shards=${SLURM_ARRAY_TASK_COUNT:?run as an array job}
shard_index=${SLURM_ARRAY_TASK_ID:?run as an array job}
omniretarget-jax batch --input "$input" --output "$output" --robot-config "$profile" \
  --num-shards "$num_shards" --shard-index "$shard_index" --workers "${SLURM_CPUS_PER_TASK:-8}"
