#!/usr/bin/env bash
# The benchmark on the `small` preset (issue 15), as resumable lanes: each command skips the rows
# its store already holds and each training stage resumes from its partial checkpoint, so a lane
# killed at any point is rerun, never restarted. Rows go to results/store-small; checkpoints, the
# shared anchors and the scene cache to runs/. One torch thread per process; two lanes at a time
# on a 2-core machine. Run `anchors` first (every other lane starts from those anchors).
#
# Only what git holds outlives a session on these machines (runs/ is ignored and may be gone next
# time), so each finished anchor (weights only, ~18 MB; the hours of the benchmark) is copied to
# results/anchors/ and committed, and every lane first restores the committed ones into runs/anchors.
#
#   scripts/benchmark.sh anchors   # det anchors of seeds 0, 1, 2 and the seg anchor of seed 0 (stage 1
#                                  # only, one at a time on two threads: faster than two on one each)
#   scripts/benchmark.sh core      # seed by seed: the det anchor, then sweeps/mjp_core.toml (Ada3D's
#                                  # recipe, the control, random cells / thinning, geometric, the paper's
#                                  # MJP at r = 0.5): issue 14's comparisons first, on two threads
#   scripts/benchmark.sh finetune-lr  # the control and Ada3D's recipe with finetuning at a tenth of
#                                  # the schedule's learning rates (sweeps/mjp_finetune_lr.toml), seed by seed
#   scripts/benchmark.sh ratio     # Table I: det r = 0 ... 0.6, seeds 0-2
#   scripts/benchmark.sh seg       # Table II: seg r = 0 ... 0.6, seed 0
#   scripts/benchmark.sh views     # views 1, 2, 4, 6 at r = 0.5, seed 0
#   scripts/benchmark.sh methods   # Table III at matched GFLOPs, det, seeds 0-2
#   scripts/benchmark.sh design    # the MJP design ablation (sweeps/mjp_design.toml), seeds 0-2
#   scripts/benchmark.sh probe     # each MJP design's predictor after stage 2 only (on the det seed-0
#                                  # anchor, r = 0.5): object voxels / tokens kept before stages 3-4
#   scripts/benchmark.sh finish    # one interleaved latency pass, then the report
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS=1
mjp=.venv/bin/mjpbench
store=results/store-small
kept=results/anchors

# Every finished anchor of folder $1 into folder $2 (the same <task>-<preset>-<key>/stage1.pt
# layout), never over a file already there. A partial checkpoint has another name: never copied.
copy_anchors() {
  local d
  for d in "$1"/*/; do
    [ -f "$d/stage1.pt" ] || continue
    mkdir -p "$2/$(basename "$d")"
    cp -n "$d/stage1.pt" "$2/$(basename "$d")/"
  done
}
persist_anchors() { copy_anchors runs/anchors "$kept"; }  # into results/anchors, to be committed

mkdir -p runs/anchors
copy_anchors "$kept" runs/anchors
case "${1:-}" in
  anchors)
    for job in "det 0" "det 1" "det 2" "seg 0"; do
      set -- $job
      OMP_NUM_THREADS=2 $mjp train --preset small --task "$1" --ratio 0 --stop-after 1 --seed "$2" \
        --curve-points 8 --out "runs/anchor-$1-s$2"
      cp -n "runs/anchor-$1-s$2/run.json" "results/lanes/anchor-$1-small-s$2.json"  # the training run's, not a later skip's
      persist_anchors
    done
    ;;
  core)
    for seed in 0 1 2; do
      OMP_NUM_THREADS=2 $mjp train --preset small --task det --ratio 0 --stop-after 1 --seed "$seed" \
        --curve-points 8 --out "runs/anchor-det-s$seed"
      cp -n "runs/anchor-det-s$seed/run.json" "results/lanes/anchor-det-small-s$seed.json"  # the training run's, not a later skip's
      persist_anchors
      OMP_NUM_THREADS=2 $mjp run sweeps/mjp_core.toml --seeds "$seed" --store "$store" --work runs
    done
    ;;
  finetune-lr) OMP_NUM_THREADS=2 $mjp run sweeps/mjp_finetune_lr.toml --store "$store" --work runs ;;
  ratio)   $mjp sweep ratio --task det --from 0 --to 0.6 --seeds 0,1,2 --store "$store" ;;
  seg)     $mjp sweep ratio --task seg --from 0 --to 0.6 --seeds 0 --store "$store" ;;
  views)   $mjp sweep views --views 1,2,4,6 --task det --seeds 0 --store "$store" ;;
  methods) $mjp compare-methods --task det --seeds 0,1,2 --store "$store" ;;
  design)  $mjp run sweeps/mjp_design.toml --store "$store" ;;
  probe)
    designs=(mjp_heatmap mjp_camheat mjp mjp_lidar mjp_occupied mjp_consfg mjp_distill mjp_fusedin mjp_std)
    for m in "${designs[@]}"; do
      $mjp train --preset small --task det --ratio 0.5 --seed 0 --method "$m" --stop-after 2 --out "runs/probe/$m"
    done
    .venv/bin/python benchmarks/keep_rules_zero_shot.py --rules none --runs "${designs[@]/#/runs/probe/}" \
      > results/lanes/predictor-probe-det-small-s0-r0.5.txt
    ;;
  finish)
    $mjp latency --store "$store" --work runs
    $mjp report --store "$store" --out results/report-small
    ;;
  *)
    echo "usage: $0 anchors|core|finetune-lr|ratio|seg|views|methods|design|probe|finish" >&2
    exit 2
    ;;
esac
