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
#                                  # only, two workers on one thread each: 1.5x one on two threads)
#   scripts/benchmark.sh core      # seed by seed: the det anchor (two threads), then sweeps/mjp_core.toml
#                                  # (Ada3D's recipe, the control, random cells / thinning, geometric, the
#                                  # paper's MJP at r = 0.5; two runs at a time): issue 14's comparisons first
#   scripts/benchmark.sh seg-core  # the seg anchor of seed 0 (two threads), then sweeps/seg_core.toml: the
#                                  # control, the best design at r = 0.3 and 0.5, random thinning at 0.5,
#                                  # the paper's MJP at r = 0.3 and 0.5 (issue 14's segmentation targets;
#                                  # Table II's r = 0.3 / 0.5 rows)
#   scripts/benchmark.sh seg-seeds # the seg anchors of seeds 1-2 (two workers, one thread each), then the
#                                  # control and the best design at r = 0.3 and 0.5 on those seeds: issue
#                                  # 14's segmentation targets with intervals over seeds 0-2
#   scripts/benchmark.sh sample-seeds  # mjp_ada3d_sample on det seeds 1-2 (one worker): the runs the
#                                  # pre-registered best-design rule put ahead of the baselines
#   scripts/benchmark.sh finetune-lr  # the control and Ada3D's recipe with finetuning at a tenth of
#                                  # the schedule's learning rates (sweeps/mjp_finetune_lr.toml), seed by seed
#   scripts/benchmark.sh ratio     # Table I: det r = 0 ... 0.6, the paper's MJP and the best design, seed 0 then 1-2
#   scripts/benchmark.sh seg       # Table II: seg r = 0 ... 0.6, seed 0
#   scripts/benchmark.sh views     # views 1, 2, 4, 6 at r = 0.5, seed 0
#   scripts/benchmark.sh methods   # Table III at matched GFLOPs, det, seed 0 then seeds 1-2 (two processes; the control
#                                  # and the MJP designs' rows are the core sweep's, reused)
#   scripts/benchmark.sh seg-methods  # Table III's mIoU column: the model-pruning baselines, magnitude, then
#                                  # the input references and the oracle on seg, seed 0 then seeds 1-2, at the
#                                  # paper MJP's seg GFLOPs (one process; the workers run them too)
#   scripts/benchmark.sh best-refs # random cells and the geometric rule at the best design's GFLOPs
#                                  # (compare-methods --match-to BEST_DESIGN), det, seeds 0-2 (one worker)
#   scripts/benchmark.sh best-matched  # the best design at the paper MJP's GFLOPs (compare-methods: its drop
#                                  # ratio matched), det, seeds 0-2 (one worker)
#   scripts/benchmark.sh design    # the MJP design ablation (sweeps/mjp_design.toml), seed 0 then seeds 1-2
#   scripts/benchmark.sh probe     # each MJP design's predictor after stage 2 only (on the det seed-0
#                                  # anchor, r = 0.5): object voxels / tokens kept before stages 3-4
#   scripts/benchmark.sh rebuild   # seed 2's control and best design trained again (sweeps/latency_rebuild.toml)
#                                  # into a scratch store, for their saved models: checked against the committed
#                                  # rows (results/lanes/rebuild-check.txt), then timed beside their anchor
#   scripts/benchmark.sh worker 1  # (and `worker 2` beside it) every lane still to run, split between the
#                                  # two workers by the runs' folder locks: the way to resume the benchmark
#   scripts/benchmark.sh pause     # (and `resume`) stop / continue the lanes' processes, e.g. for CI beside them
#   scripts/benchmark.sh left      # every lane's runs with no row yet (`--left`: what each holds to
#                                  # resume from, and the anchor it waits for); trains nothing
#   scripts/benchmark.sh finish    # one interleaved latency pass, then the report and the README's headline
#   scripts/benchmark.sh keep      # before a session ends, beside the lanes still running: every finished
#                                  # anchor, every anchor's and run's partial state into results/, and a
#                                  # latency pass over the saved models this machine holds (commit it all)
#   scripts/benchmark.sh save      # keep's copies alone, without the latency pass (under a second): to
#                                  # commit a run's hours mid-session; each such commit of ~50 MB per run
#                                  # in flight counts against the submission's size, so keep and save
#                                  # measure it first (tools/submission_size.py) and keep no partial
#                                  # state that would take it past its caps
set -euo pipefail
# BENCH_ROOT: the checkout whose results/ and runs/ the lanes use (default this script's); a lane can
# run a frozen copy of the code (a worktree's scripts/ and, through PYTHONPATH, its src/) on them.
cd "${BENCH_ROOT:-$(dirname "$0")/..}"
export OMP_NUM_THREADS=1
mjp=.venv/bin/mjpbench
store=results/store-small
kept=results/anchors

# One interleaved latency pass over every saved model this machine holds. Over 8 held-out samples,
# not the command's default 2: a pruned model's kept cells vary from scene to scene, and over 2
# samples one pass put a run at 1.025x its anchor that 8 put at 0.848x.
latency_pass() {
  $mjp latency --store "$store" --work runs --samples 8 --repeats 40
}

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
# An anchor cut by the end of a session may have its partial checkpoint committed beside where its
# weights will go (results/anchors/<key>/stage1.partial.pt, with optimizer state: ~53 MB): it is
# restored so that the stage resumes where it was, and dropped from results/ once the anchor is done.
restore_partials() {
  local d
  for d in "$kept"/*/; do
    [ -f "$d/stage1.partial.pt" ] && [ ! -f "$d/stage1.pt" ] || continue
    mkdir -p "runs/anchors/$(basename "$d")"
    [ -f "runs/anchors/$(basename "$d")/stage1.pt" ] || cp -n "$d/stage1.partial.pt" "runs/anchors/$(basename "$d")/"
  done
}
keep_partials() {  # the other way: an unfinished anchor's latest partial into results/anchors
  local d
  for d in runs/anchors/*/; do
    [ -f "$d/stage1.partial.pt" ] && [ ! -f "$d/stage1.pt" ] || continue
    mkdir -p "$kept/$(basename "$d")"
    cp "$d/stage1.partial.pt" "$kept/$(basename "$d")/"
  done
}
# Likewise a run cut by the end of a session: `keep` copies the folder of every run whose row is not
# in the store yet (its last finished stage and the checkpoint of the stage it was in, ~55 MB, and a
# matched run's knob search) to
# results/partials/<run>/, to be committed; every lane puts a kept folder back into runs/runs/ when
# runs/ has lost it (a folder runs/ still holds is newer: never overwritten), and drops the kept
# copy of a run whose row has landed.
restore_runs() {
  local d run
  for d in results/partials/*/; do
    [ -d "$d" ] || continue
    run=$(basename "$d")
    if [ -f "$store/rows/$run.json" ]; then rm -r "$d"; continue; fi
    [ -d "runs/runs/$run" ] && continue
    mkdir -p "runs/runs/$run"
    cp "$d"* "runs/runs/$run/"
  done
}
keep_runs() {
  local d f run latest
  for d in runs/runs/*/; do
    [ -d "$d" ] || continue
    run=$(basename "$d")
    [ -f "$store/rows/$run.json" ] && continue
    # its checkpoints, and a matched run's knob search (match.json: the knob it trains at)
    compgen -G "$d*.pt" > /dev/null || [ -f "${d}match.json" ] || continue
    rm -rf "results/partials/$run"
    mkdir -p "results/partials/$run"
    # Of an MJP run's finished stages only the last is kept: a resumed run loads that one and the
    # partial checkpoint of the stage after it (train/trainer.py), never the stages before it, and
    # each ~18 MB kept counts against the submission's size.
    latest=$(cd "$d" && compgen -G "stage[234].pt" | sort | tail -n 1 || true)
    for f in "$d"*.pt; do
      [ -f "$f" ] || continue
      case $(basename "$f") in stage[234].pt) [ "$(basename "$f")" = "$latest" ] || continue ;; esac
      cp "$f" "results/partials/$run/"
    done
    if [ -f "${d}match.json" ]; then cp "${d}match.json" "results/partials/$run/"; fi
  done
}
persist_anchors() {  # into results/anchors, to be committed
  local d
  copy_anchors runs/anchors "$kept"
  for d in "$kept"/*/; do
    if [ -f "$d/stage1.pt" ] && [ -f "$d/stage1.partial.pt" ]; then rm "$d/stage1.partial.pt"; fi
  done
}

# What keep and save leave in results/ for git: every finished anchor, then the partial state of the
# anchors and runs in flight, unless committing it would take this session's submission past
# tools/submission_size.py's caps (a stop over the landing's limits lands nothing at all: on
# 2026-12-24 six commits of partial checkpoints lost a session's rows). Then results/ keeps the
# partial state HEAD has (the finished anchors stay) and this fails, saying so.
# SUBMISSION_BASE: the landed commit, where main's reflog starts earlier (a machine kept from a
# session whose stop landed: its commits count as landed, not as this stop's).
measure_submission() { .venv/bin/python tools/submission_size.py ${SUBMISSION_BASE:+--base "$SUBMISSION_BASE"} --with results/partials "$kept"; }
keep_state() {
  persist_anchors
  keep_partials
  keep_runs
  measure_submission && return 0
  drop_uncommitted_partials
  measure_submission || true
  echo "$0: the partial state in flight was not kept (the submission's size, above); commit the rest" >&2
  return 1
}
drop_uncommitted_partials() {  # results/partials and the anchors' partial checkpoints back to HEAD's
  local f
  git checkout -q HEAD -- results/partials 2> /dev/null || true
  git clean -fdq results/partials
  for f in "$kept"/*/stage1.partial.pt; do
    [ -f "$f" ] || continue
    if git ls-files --error-unmatch "$f" > /dev/null 2>&1; then git checkout -q HEAD -- "$f"; else rm "$f"; fi
  done
}

# The stage-1 anchor of task $1, seed $2 on $3 threads, its learning curve at 8 points; its run.json
# (the training run's, not a later skip's) and its progress lines kept for git.
anchor() {
  OMP_NUM_THREADS=$3 $mjp train --preset small --task "$1" --ratio 0 --stop-after 1 --seed "$2" \
    --curve-points 8 --out "runs/anchor-$1-s$2" >> "runs/anchor-$1-s$2.log" 2>&1
  cp -n "runs/anchor-$1-s$2/run.json" "results/lanes/anchor-$1-small-s$2.json"
  cp "runs/anchor-$1-s$2.log" "results/lanes/anchor-$1-small-s$2.log"
}

# One worker: the anchors "task seed task seed ..." one after another on one thread.
anchor_worker() {
  local failed=0
  while [ "$#" -ge 2 ]; do
    anchor "$1" "$2" 1 || failed=1
    persist_anchors
    shift 2
  done
  return "$failed"
}

# Two workers side by side, one thread each: 1.5x the throughput of one anchor on two threads
# (2026-12-17, two-sweep det: 0.68 it/s each side by side against 0.85-0.9 it/s alone;
# results/lanes/README.md). An anchor already trained is skipped at once.
anchor_workers() {
  local failed=0 a b
  anchor_worker $1 & a=$!
  anchor_worker $2 & b=$!
  wait "$a" || failed=1
  wait "$b" || failed=1
  return "$failed"
}

# The lanes' grids, one function each; the arguments after a function's own are added to its
# commands, so `left` lists every lane's runs with the lanes' own commands and --left.
best_design() { .venv/bin/python -c 'from mjpbench.model.design import BEST_DESIGN; print(BEST_DESIGN)'; }
core_grid() { $mjp run sweeps/mjp_core.toml --seeds "$1" --jobs 2 --store "$store" --work runs "${@:2}"; }
seg_core_grid() { $mjp run sweeps/seg_core.toml --jobs 2 --store "$store" --work runs "$@"; }
seg_seeds_grid() {  # seg_core's control and best design on seeds 1-2 (the paper's MJP stays seed 0: Table II)
  $mjp run sweeps/seg_core.toml --seeds 1,2 --methods "anchor_ft,$(best_design)" --jobs 2 --store "$store" --work runs "$@"
}
ratio_grids() {  # seeds $1: the paper's MJP, then the best design from r = 0.1 (at r = 0 it prunes nothing:
  # the anchor, as the paper's MJP at r = 0 is)
  $mjp sweep ratio --task det --method mjp --from 0 --to 0.6 --seeds "$1" --jobs 2 --store "$store" "${@:2}"
  $mjp sweep ratio --task det --method "$(best_design)" --from 0.1 --to 0.6 --seeds "$1" --jobs 2 --store "$store" "${@:2}"
}
seg_grid() { $mjp sweep ratio --task seg --from 0 --to 0.6 --seeds 0 --jobs 2 --store "$store" "$@"; }
views_grid() { $mjp sweep views --views 1,2,4,6 --task det --seeds 0 --jobs 2 --store "$store" "$@"; }
model_pruning=weight,filter,structural,learned,magnitude  # Table III's model-pruning baselines and magnitude
input_refs=random,random_cells,geometric,lidar_density,feature_magnitude,oracle,anchor_ft  # its input references,
# the oracle and the control
baselines_grid() {  # Table III's model-pruning baselines, magnitude and mjp_std, seeds $1
  $mjp compare-methods --task det --seeds "$1" --store "$store" --methods "$model_pruning,mjp_std" "${@:2}"
}
input_refs_grid() { $mjp compare-methods --task det --seeds "$1" --store "$store" --methods "$input_refs" "${@:2}"; }
seg_baselines_grid() {  # Table III's mIoU column: the model-pruning baselines and magnitude on seg, seeds $1, at
  # the paper MJP's seg GFLOPs (its seg run at r = 0.5: seed 0's is seg-core's, seeds 1-2's are made here
  # first, as each seed's matched target); the paper averages det and seg
  $mjp compare-methods --task seg --seeds "$1" --store "$store" --methods "$model_pruning" "${@:2}"
}
seg_refs_grid() { $mjp compare-methods --task seg --seeds "$1" --store "$store" --methods "$input_refs" "${@:2}"; }
best_refs_grid() {
  $mjp compare-methods --task det --seeds 0,1,2 --methods random_cells,geometric --match-to "$(best_design)" \
    --store "$store" --work runs "$@"
}
best_matched_grid() { $mjp compare-methods --task det --seeds 0,1,2 --methods "$(best_design)" --store "$store" --work runs "$@"; }
design_grid() { $mjp run sweeps/mjp_design.toml --seeds "$1" --jobs 2 --store "$store" "${@:2}"; }

mkdir -p runs/anchors runs/runs
copy_anchors "$kept" runs/anchors
restore_partials
restore_runs
case "${1:-}" in
  keep)  # before a session ends: what the lanes in flight would lose with runs/, into results/ for git
    failed=0
    keep_state || failed=1
    # A run's saved model (~19 MB) is not kept: it is timed here, beside its seed's anchor, while
    # this machine still holds it (the x anchor ratio compares with other machines' passes).
    if compgen -G "runs/runs/*/final_model.pt" > /dev/null; then
      latency_pass
      $mjp report --store "$store" --out results/report-small --readme README.md --paper-scale results/paper_gflops/paper_gflops.json
    fi
    exit "$failed"
    ;;
  save) keep_state ;;  # keep's copies alone, mid-session (commit only after an hour or more of training)
  anchors)
    anchor_workers "det 0 det 2" "det 1 seg 0"
    ;;
  core)
    for seed in 0 1 2; do
      anchor det "$seed" 2
      persist_anchors
      OMP_NUM_THREADS=2 core_grid "$seed"
    done
    ;;
  seg-core)
    anchor seg 0 2
    persist_anchors
    OMP_NUM_THREADS=2 seg_core_grid
    ;;
  seg-seeds)
    anchor_workers "seg 1" "seg 2"
    seg_seeds_grid
    ;;
  sample-seeds)  # the best-design rule's first step held (results/lanes/README.md): the det sample on seeds 1-2
    $mjp run sweeps/mjp_core.toml --seeds 1,2 --methods mjp_ada3d_sample --jobs 1 --store "$store" --work runs
    ;;
  finetune-lr) OMP_NUM_THREADS=2 $mjp run sweeps/mjp_finetune_lr.toml --jobs 2 --store "$store" --work runs ;;
  ratio)   # the paper's MJP, then the best design (issue 14: side by side in Table I and the ratio figure)
    # (which design is the best is the code's BEST_DESIGN, set by the pre-registered rule: the report's
    # "MJP designs against issue 14's targets" reads that rule off the store); seed 0 of every point
    # first, then seeds 1-2, so that each point has a row before any gets its third seed
    for seeds in 0 1,2; do ratio_grids "$seeds"; done
    ;;
  seg)     seg_grid ;;
  views)   views_grid ;;
  seg-methods)  # Table III on seg, seed 0 then seeds 1-2: the baselines, then the input references (one process)
    for seeds in 0 1,2; do
      seg_baselines_grid "$seeds" --work runs
      seg_refs_grid "$seeds" --work runs
    done
    ;;
  methods)  # a matched comparison runs in one process: two of them, on disjoint methods, use both cores;
    # seed 0 of every method first (a comparison runs method by method), so that each method has a
    # row before any gets its third seed
    failed=0
    for seeds in 0 1,2; do
      baselines_grid "$seeds" & a=$!
      input_refs_grid "$seeds" & b=$!
      wait "$a" || failed=1; wait "$b" || failed=1
    done
    exit "$failed"
    ;;
  best-refs)  # the input references that spend less than the best design at r = 0.5, at its GFLOPs instead
    # (issue 14 states its targets at matched compute; random thinning at r = 0.5 already spends it)
    best_refs_grid
    ;;
  best-matched)  # Table III's best-design row at the paper MJP's GFLOPs: its drop ratio searched on the saved
    # models of its runs at r = 0.5 (recorded in match.json, which keep carries to other machines)
    best_matched_grid
    ;;
  design)  for seeds in 0 1,2; do design_grid "$seeds"; done ;;  # seed 0 of every design first
  worker)  # every lane still to run, in the benchmark's order; start `worker 1` and `worker 2` side by
    # side (one thread each). A process locks each run's folder while it trains it (mjpbench.work_lock),
    # so the two split the runs between them: each leaves a run the other holds, or whose anchor or
    # matched target the other is training, to a later pass. Two passes, so that a run left in the first
    # is made in the second once what it waited for is done; runs the other still holds then are its.
    # Worker N trains the seg anchor of seed N itself, before the seg lanes that need it.
    [[ "${2:-}" =~ ^[12]$ ]] || { echo "usage: $0 worker 1|2" >&2; exit 2; }
    failed=0
    for pass in 1 2; do
      echo "worker $2: pass $pass ($(date -u +%FT%TZ))"
      baselines_grid 1,2 --work runs || failed=1
      input_refs_grid 1,2 --work runs || failed=1
      seg_baselines_grid 0 --work runs || failed=1
      [ "$pass" = 1 ] && { anchor seg "$2" 1 || failed=1; persist_anchors; }
      seg_seeds_grid --jobs 1 || failed=1  # one process per worker (the last --jobs given wins)
      for seeds in 0 1,2; do ratio_grids "$seeds" --jobs 1 || failed=1; done
      for seeds in 0 1,2; do design_grid "$seeds" --jobs 1 || failed=1; done
      views_grid --jobs 1 || failed=1
      seg_grid --jobs 1 || failed=1
      seg_refs_grid 0 --work runs || failed=1
      seg_baselines_grid 1,2 --work runs || failed=1  # Table III's mIoU column on seeds 1-2 last
      seg_refs_grid 1,2 --work runs || failed=1
    done
    exit "$failed"
    ;;
  pause|resume)  # stop (SIGSTOP) or continue every mjpbench process of the lanes, e.g. while CI or a latency pass
    # needs the cores: a stopped run loses nothing (the seconds its row records include the pause)
    signal=$([ "$1" = pause ] && echo STOP || echo CONT)
    pids=$(pgrep -f "\.venv/bin/mjpbench (run|sweep|compare-methods|train) " || true)
    [ -n "$pids" ] && kill -"$signal" $pids
    echo "$1: ${pids:-no lane process}" | tr '\n' ' '; echo
    ;;
  left)  # every lane's runs with no row yet and what each holds to resume from; trains nothing
    core_grid 0,1,2 --left
    seg_core_grid --left
    seg_seeds_grid --left
    baselines_grid 0,1,2 --left
    input_refs_grid 0,1,2 --left
    seg_baselines_grid 0,1,2 --work runs --left
    seg_refs_grid 0,1,2 --work runs --left
    best_refs_grid --left
    best_matched_grid --left
    ratio_grids 0,1,2 --left
    seg_grid --left
    views_grid --left
    design_grid 0,1,2 --left
    ;;
  probe)
    designs=(mjp_heatmap mjp_camheat mjp mjp_lidar mjp_occupied mjp_consfg mjp_distill mjp_fusedin mjp_std)
    for m in "${designs[@]}"; do
      $mjp train --preset small --task det --ratio 0.5 --seed 0 --method "$m" --stop-after 2 --out "runs/probe/$m"
    done
    .venv/bin/python benchmarks/keep_rules_zero_shot.py --rules none --runs "${designs[@]/#/runs/probe/}" \
      > results/lanes/predictor-probe-det-small-s0-r0.5.txt
    ;;
  rebuild)  # the rebuilt models land in runs/runs/<run_id>/ (the committed rows' ids); their rows stay scratch
    $mjp run sweeps/latency_rebuild.toml --jobs 2 --store runs/rebuild-store --work runs
    .venv/bin/python benchmarks/rebuild_check.py --scratch runs/rebuild-store --store "$store" \
      > results/lanes/rebuild-check.txt
    latency_pass
    $mjp report --store "$store" --out results/report-small --readme README.md --paper-scale results/paper_gflops/paper_gflops.json
    ;;
  finish)
    latency_pass
    $mjp report --store "$store" --out results/report-small --readme README.md --paper-scale results/paper_gflops/paper_gflops.json
    ;;
  *)
    echo "usage: $0 keep|save|anchors|core|seg-core|seg-seeds|sample-seeds|finetune-lr|ratio|seg|views|methods|seg-methods|best-refs|best-matched|design|worker 1|2|pause|resume|left|probe|rebuild|finish" >&2
    exit 2
    ;;
esac
