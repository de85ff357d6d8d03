#!/usr/bin/env bash
# The paper's setting on one GPU: two 96 px cameras + EE state, the `paper` ACT preset, push at
# 100 augmented demos, then every figure into one folder. Sized to finish within 10 minutes on
# one H100/H200-class GPU with 16 CPU cores (augmentation and evaluation render on the CPUs).
#
#   bash benchmarks/gpu_pixels.sh            # on the GPU machine; figures in $OUT or ./gpu_pixels_out
#   bash benchmarks/gpu_pixels.sh --smoke    # the same commands at a tiny size (CPU, 2-7 minutes)
#
# Environment: OUT (output folder), PYTHON (default .venv/bin/python if present, else python3),
# STEPS (training steps, default 10000: 25000 -- the preset's default -- does not fit the 10
# minutes with augmentation and evaluation), WORKERS (replay processes, default nproc).
# Writes: speed.md / speed.json (benchmarks/act_speed.py on the device), run/ (the run's
# results.md, results.json, success_by_mode.png, videos), env.txt (GPU, torch, CPU), log.txt.
# ImageNet weights: used when torchvision's cache has them (resnet18-f37072fd.pth), else the
# run trains the backbones from random initialisation and env.txt says so.
set -euo pipefail

SMOKE=0
for arg in "$@"; do
  case "$arg" in
    --smoke) SMOKE=1 ;;
    -h|--help) sed -n '2,17p' "$0"; exit 0 ;;
    *) echo "gpu_pixels.sh: unknown argument $arg (use --smoke or nothing)" >&2; exit 2 ;;
  esac
done

cd "$(dirname "$0")/.."
PY="${PYTHON:-}"
if [ -z "$PY" ]; then
  if [ -x .venv/bin/python ]; then PY=.venv/bin/python; else PY=python3; fi
fi
OUT_DIR="${OUT:-gpu_pixels_out}"
mkdir -p "$OUT_DIR"
LOG="$OUT_DIR/log.txt"
: > "$LOG"

if [ "$SMOKE" = 1 ]; then
  DEVICE=cpu; DEMOS=2; STEPS="${STEPS:-3}"; EPISODES=2; ENVS=1; MODES=none,adaptive+reset
  IMAGE=32; SPEED_ARGS=(--case pixel-paper --image-size 32 --threads 1)
else
  DEVICE=cuda; DEMOS=100; STEPS="${STEPS:-10000}"; EPISODES=50; ENVS=10
  MODES=none,fixed,adaptive,reset,adaptive+reset; IMAGE=96; SPEED_ARGS=(--case pixel-paper)
fi
WORKERS="${WORKERS:-$(nproc)}"

{
  echo "date: $(date -u +%FT%TZ)"
  echo "smoke: $SMOKE, device: $DEVICE, demos: $DEMOS, steps: $STEPS, image: $IMAGE px"
  "$PY" - <<'EOF'
import os, platform, torch
print(f"torch {torch.__version__}, cuda available: {torch.cuda.is_available()}")
if torch.cuda.is_available():
    print("gpu:", torch.cuda.get_device_name(0))
print(f"cpu: {platform.processor() or platform.machine()}, {os.cpu_count()} cores")
EOF
} | tee "$OUT_DIR/env.txt"

if [ "$DEVICE" = cuda ]; then
  "$PY" -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)" || {
    echo "gpu_pixels.sh: no CUDA device here; run with --smoke on a CPU" >&2; exit 2; }
fi

SET=()
if ! "$PY" -c "from oneact_gym.policies.act import check_pretrained_weights as c; c()" \
    >/dev/null 2>&1; then
  SET=(--set pretrained_backbone=false)
  echo "ImageNet ResNet18 weights: not available, backbones start from random weights" \
    | tee -a "$OUT_DIR/env.txt"
else
  echo "ImageNet ResNet18 weights: loaded from torchvision's cache" | tee -a "$OUT_DIR/env.txt"
fi

start=$(date +%s)
echo "[1/2] act_speed on $DEVICE" | tee -a "$LOG"
"$PY" benchmarks/act_speed.py "${SPEED_ARGS[@]}" --device "$DEVICE" \
  --json "$OUT_DIR/speed.json" | tee "$OUT_DIR/speed.md"

echo "[2/2] oneact-gym run: push, pixels, paper preset, $DEMOS demos, $STEPS steps" | tee -a "$LOG"
"$PY" -m oneact_gym run --task push --obs pixels --preset paper --demos "$DEMOS" \
  --steps "$STEPS" --episodes "$EPISODES" --envs "$ENVS" --modes "$MODES" \
  --image-size "$IMAGE" --workers "$WORKERS" --device "$DEVICE" --videos 1 --no-progress \
  --out "$OUT_DIR/run" ${SET[@]+"${SET[@]}"} 2>&1 | tee -a "$LOG"

end=$(date +%s)
echo "gpu_pixels.sh: done in $((end - start)) s; figures in $OUT_DIR (run/results.md)" \
  | tee -a "$LOG"
