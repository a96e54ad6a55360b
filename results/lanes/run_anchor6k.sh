#!/usr/bin/env bash
# The det seed-0 anchor at 6000 stage-1 iterations (the plateau study of issue 13 item 1), run from a
# worktree pinned at b4c6b5b; resumable (partial checkpoints in runs/anchors every 300 s).
cd /work/main
export OMP_NUM_THREADS=2 PYTHONPATH=/work/lane-wt/src
exec .venv/bin/python -m mjpbench train --preset small --task det --ratio 0 --stop-after 1 --seed 0 \
  --iters 6000,750,750,750 --curve-points 8 \
  --out runs/lane/det-s0-6k --anchors runs/anchors --cache runs/cache
