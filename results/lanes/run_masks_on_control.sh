#!/usr/bin/env bash
# The control's and mjp_ada3d's weights (det seed 0) under stage-2 masks of different predictor budgets.
set -uo pipefail
cd /work/main; export OMP_NUM_THREADS=1
D=runs/runs/det-small-mjp_ada3d-r0.50-v1-s0-70e43de9; C=runs/runs/det-small-anchor_ft-r0.50-v1-s0-70e43de9
for M in $D/stage2.pt runs/probe/ada3d-s2-3000/stage2.pt runs/probe/ada3d-s2-1500/stage2.pt; do
  echo "\$ .venv/bin/python benchmarks/pruned_modality.py --masks $M --weights $C/final_model.pt $D/final_model.pt --variants both"
  .venv/bin/python benchmarks/pruned_modality.py --masks $M --weights $C/final_model.pt $D/final_model.pt --variants both
done
