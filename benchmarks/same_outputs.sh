#!/usr/bin/env bash
# The small outputs a refactor must reproduce bit for bit: a state and a camera dataset, a trained
# policy, a small `run` (its cached evaluations, results.csv) and a small `bench` (its cells,
# results.csv).
#   benchmarks/same_outputs.sh produce ONEACT_GYM OUT    write them with that `oneact-gym`
#   python benchmarks/same_outputs.py OLD_OUT NEW_OUT    compare two such folders
set -euo pipefail
[ "$1" = produce ] || { echo "usage: $0 produce ONEACT_GYM OUT" >&2; exit 2; }
cli=$2 out=$3
rm -rf "$out" && mkdir -p "$out"
"$cli" augment --task push --demos 3 --out "$out/data_state" --no-progress >/dev/null
"$cli" augment --task stack --demos 2 --obs pixels --image-size 64 --out "$out/data_pixels" \
  --no-progress >/dev/null
"$cli" train --data "$out/data_state" --steps 4 --seed 0 --out "$out/train" --no-progress \
  --no-tensorboard >/dev/null
"$cli" run --task push --demos 3 --steps 3 --modes none,adaptive+reset,fixed --episodes 2 \
  --envs 2 --videos 0 --max-steps 15 --no-progress --out "$out/run" >/dev/null
"$cli" bench --budget smoke --tasks push --demos 3 --episodes 2 --steps 2 --envs 2 \
  --max-steps 10 --out "$out/bench" --no-progress >/dev/null
echo "outputs of $cli in $out"
