#!/usr/bin/env bash
# Stage 2 of mjp_ada3d (det seed 0, r = 0.5) at longer predictor budgets, from main's code.
set -euo pipefail
cd /work/main; export OMP_NUM_THREADS=1
for b in 3000 1500; do
  .venv/bin/mjpbench train --preset small --task det --ratio 0.5 --seed 0 --method mjp_ada3d \
    --iters 6000,$b,750,750 --stop-after 2 --out runs/probe/ada3d-s2-$b
done
