#!/usr/bin/env bash
# The CUDA path, checked in one prepared run on a machine with a GPU (about 10 minutes):
#   1. the test suite (the CPU tests must pass there too),
#   2. the training-step benchmark on the GPU in fp32 and bf16 (sequences/s, bf16_speedup),
#   3. the planner benchmark on the GPU (time and memory against TorchRL's CEMPlanner),
#   4. a 200-step `paper` preset run on a generated 64 px dataset, then a resume to 210 steps.
# Usage: bash benchmarks/gpu_check.sh [OUT_DIR]     (prints the GPU's name first; logs under OUT_DIR)
set -euo pipefail
OUT=${1:-runs/gpu-check}
PY=${PY:-.venv/bin/python}
export MUJOCO_GL=${MUJOCO_GL:-egl} RL_WARNINGS=0 MPLBACKEND=Agg
mkdir -p "$OUT"
$PY -c "import torch; assert torch.cuda.is_available(), 'no CUDA device'; print('GPU:', torch.cuda.get_device_name(0))" \
    | tee "$OUT/gpu.txt"
$PY -m pytest -q -x 2>&1 | tail -3 | tee "$OUT/tests.txt"
$PY benchmarks/bench_train_step.py --device cuda --presets cpu paper --precision fp32 bf16 | tee "$OUT/train_step.txt"
$PY benchmarks/bench_planner.py --device cuda --image-size 64 --ngf 32 --action-mode push | tee "$OUT/planner.txt"
$PY -m evf_rl generate --out "$OUT/data" --objects 8 --pushes-per-object 20 --workers 4
$PY -m evf_rl train --data "$OUT/data" --preset paper --out "$OUT/paper" --steps 200 --device cuda
$PY -m evf_rl train --data "$OUT/data" --out "$OUT/paper" --resume --steps 210 --device cuda
$PY -c "import json; s = json.load(open('$OUT/paper/summary.json')); print('paper preset:', s['steps'], 'steps,', \
round(s['sequences_per_s'], 2), 'sequences/s')" | tee "$OUT/paper.txt"
