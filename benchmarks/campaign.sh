#!/usr/bin/env bash
# The baselines' protocol at 0.3.0 (the issue "The baselines at 0.3.0"), as resumable steps.
#
# Each step is a dgbench command that carries on where a killed run stopped. Run a step from a
# git worktree of a fixed commit, so that edits on main never change the code under it; its
# outputs go to main's results/ (and tuned files to main's dgbench/data/tuned/). The script
# commits nothing: `pending` (run now and then) packs the runs in progress and prints what
# there is to commit, and the commands that would commit it:
#
#   git worktree add ../run HEAD && cd ../run              # from the main checkout
#   benchmarks/campaign.sh refine bo                       # steps in order
#   benchmarks/campaign.sh pending                         # what to commit in main, and how
#
# MAIN (the main checkout, where outputs go) defaults to the first worktree git lists, the one
# this worktree was made from; WORKERS defaults to 2.
# Steps (each needs the ones before it where noted; a worktree made before a tuned file was
# committed does not see it: make a new worktree after `grid`, `refine` and `bo`):
#   grid        8 x 8 fixed pairs x 200 trials on blocks_3_6          (12,800 episodes)
#   refine      5 x 5 at half the step around the best pair            (16 new pairs x 200)
#   bo          SMAC3, 100 evaluations x 200 trials                    (20,000 episodes)
#   table       random, grid_search, bo, online_ik, online_reachability x 4 setups x 2,000 trials
#               (needs grid/refine and bo; iteration rows of the first 50 trials only)
#   obstacles   grid_search and random on blocks_0 ... blocks_9, 500 trials each (needs refine)
#   params      each meta-parameter around the tuned pair on blocks_3_6 and cluttered_household, 300 trials a point
#   score       LEADERBOARD.md and its figure
#   status      trials stored per run (table and mc table) and training's episodes; changes nothing
#   pending     packs the runs in progress and prints the outputs main has to commit (commits nothing)
# The trained meta-controllers (the issue "Trained meta-controllers at 0.3.0"), started at the grid
# search's tuned pair (dgbench train mc's default --init-mean tuned), with a compressed std
# schedule (STD_EVERY episodes per 0.05 step, default 500: 15,000 episodes, 2.6 h on 2 cores each):
#   train_tl, train_t, train_l   dgbench train mc, resumable (t and l need refine's tuned pair)
#   export      each variant's checkpoint, slim, to dgbench/data/mc/<variant>.zip (what the agents load)
#   mc_table    mc_tl, mc_t, mc_l (or MC_AGENTS) x 4 setups x 2,000 trials (needs export, from a worktree made after it,
#               so that the agents load the shipped checkpoints by default and their names carry no path)
#   (benchmarks/ship_and_eval.sh VARIANT EPISODES chains the last three for one variant: it waits for
#   its training, exports it, then evaluates from a fresh worktree, stopping where main has something
#   to commit first.)
set -euo pipefail
MAIN=${MAIN:-$(git worktree list --porcelain | awk 'NR == 1 { print $2 }')}  # the main checkout: outputs go there
W=${WORKERS:-2}
HERE=$(pwd)
if [ "$(realpath "$HERE")" = "$(realpath "$MAIN")" ]; then
  echo "run this from a git worktree of a fixed commit, not from MAIN itself (see the header)" >&2; exit 2
fi
# This worktree's code, not the editable install's: dgbench, and the built-in agents under
# their installed name (agents/ installs as dgbench_agents).
mkdir -p "$HERE/.campaign" && ln -sfn "$HERE/agents" "$HERE/.campaign/dgbench_agents"
export PYTHONPATH="$HERE/.campaign:$HERE"
# Every command's wall time, appended to a committed table (a resumed command gets one line per
# stretch; their sum is its wall time): start and end (UTC), seconds, exit status, commit, command.
TIMES="$MAIN/results/campaign_times.tsv"
COMMIT=$(git -C "$HERE" rev-parse --short HEAD)  # the worktree's fixed commit, the code every step runs
times_line() {  # status, start, start seconds, command...
  local rc=$1 t0=$2 s0=$3; shift 3
  [ -s "$TIMES" ] || printf 'start\tend\tseconds\tstatus\tcommit\tcommand\n' >> "$TIMES"
  printf '%s\t%s\t%s\t%s\t%s\tdgbench %s\n' "$t0" "$(date -u +%FT%TZ)" "$(( $(date +%s) - s0 ))" "$rc" \
    "$COMMIT" "$*" >> "$TIMES"
}
dg() {
  local t0 s0 rc=0
  t0=$(date -u +%FT%TZ); s0=$(date +%s)
  # A stopped campaign still records the stretch it ran: status 143 (TERM) or 130 (Ctrl-C).
  # bash runs the trap only once its foreground child has exited, so stop a campaign by its
  # process group (kill -- -PGID, what Ctrl-C and the end of a session do); a kill -9 records nothing.
  trap 'times_line 143 "$t0" "$s0" "$@"; exit 143' TERM
  trap 'times_line 130 "$t0" "$s0" "$@"; exit 130' INT
  python -m dgbench.cli "$@" || rc=$?
  trap - TERM INT
  times_line "$rc" "$t0" "$s0" "$@"
  return "$rc"
}
# Tuning and sweep outputs land in main through links, so that the files they write record
# paths relative to the repository (results/tuning/...), not this machine's folders.
# (The worktree's checked-out copy of those folders is replaced by the link; nothing is
# committed from a worktree.)
for d in tuning sweeps; do
  mkdir -p "$MAIN/results/$d"
  if [ ! -L "$HERE/results/$d" ]; then rm -rf "$HERE/results/$d"; ln -s "$MAIN/results/$d" "$HERE/results/$d"; fi
done

step_grid() {
  dg tune grid --setup blocks_3_6 --values 8 --trials 200 --workers "$W" --out results/tuning/grid/blocks_3_6 \
    --tuned "$MAIN/dgbench/data/tuned/grid_search.json"
}
step_refine() {
  dg tune grid --setup blocks_3_6 --values 8 --trials 200 --refine --workers "$W" \
    --out results/tuning/grid/blocks_3_6 --tuned "$MAIN/dgbench/data/tuned/grid_search.json"
}
step_bo() {
  dg tune bo --setup blocks_3_6 --iterations 100 --trials 200 --seed 0 --workers "$W" \
    --out results/tuning/bo/blocks_3_6 --tuned "$MAIN/dgbench/data/tuned/bo.json"
}
step_table() {
  for a in grid_search random bo online_reachability online_ik; do
    for s in blocks_3_6 blocks_7_9 household cluttered_household; do
      dg run --agent "$a" --setup "$s" --trials 2000 --iterations sample --workers "$W" --out "$MAIN/results"
    done
  done
}
step_obstacles() {
  dg sweep obstacles --agent grid_search --agent random --trials 500 --workers "$W" \
    --out results/sweeps/obstacles --figure "$MAIN/docs/obstacles.png"
}
step_params() {
  for s in blocks_3_6 cluttered_household; do
    dg sweep params --setup "$s" --trials 300 --workers "$W" --out results/sweeps/fig5 \
      --figure "$MAIN/docs/fig5_$s.png" --with "$MAIN/results"
  done
}
STD_EVERY=${STD_EVERY:-500}
MC_EPISODES=${MC_EPISODES:-$((30 * STD_EVERY))}  # the paper's 150,000 at its 5,000, in proportion
SEED=${SEED:-0}  # SEED=1 ...: another seed of the same training, beside seed_0
train_variant() {
  dg train mc --variant "$1" --episodes "$MC_EPISODES" --workers "$W" --std-every "$STD_EVERY" --seed "$SEED" \
    --out "$MAIN/results/training/mc_$1/seed_$SEED"
}
step_train_tl() { train_variant tl; }
step_train_t() { train_variant t; }
step_train_l() { train_variant l; }
step_export() {
  for v in ${MC_VARIANTS:-tl t l}; do  # MC_VARIANTS=tl: the one trained so far
    (cd "$MAIN" && dg train export-mc --checkpoint "results/training/mc_$v/seed_0/checkpoint.zip" --out "dgbench/data/mc/$v.zip")
  done
}
step_mc_table() {
  for a in ${MC_AGENTS:-mc_tl mc_t mc_l}; do  # MC_AGENTS=mc_tl: one variant, while the others train
    for s in ${MC_SETUPS:-blocks_3_6 blocks_7_9 household cluttered_household}; do  # MC_SETUPS: another order
      dg run --agent "$a" --setup "$s" --trials 2000 --iterations sample --workers "$W" --out "$MAIN/results"
    done
  done
}
step_score() {
  (cd "$MAIN" && dg score --results results --leaderboard LEADERBOARD.md --against grid_search)
}

status() {
  # Trials stored per run of the table and the mc table (finished file or parts), and training's episodes.
  (cd "$MAIN" && python - <<'PY'
import glob, os
import pyarrow.parquet as pq
def n(path):
    rows = pq.read_metadata(path).num_rows if os.path.exists(path) else 0
    parts = glob.glob(path[: -len(".parquet")] + ".parts/*.trials.parquet")
    return rows + sum(pq.read_metadata(p).num_rows for p in parts)
for a in ("grid_search", "random", "bo", "online_reachability", "online_ik", "mc_tl", "mc_t", "mc_l"):
    print(f"{a:20s}", "  ".join(f"{s} {n(f'results/{s}/{a}.parquet'):4d}" for s in ("blocks_3_6", "blocks_7_9", "household", "cluttered_household")))
for v in ("tl", "t", "l"):
    log = f"results/training/mc_{v}/seed_0/episodes.parquet"
    print(f"training mc_{v}: {pq.read_metadata(log).num_rows if os.path.exists(log) else 0} episodes")
for sweep in ("obstacles", "fig5"):  # each point a run: trials stored per point
    runs = sorted(glob.glob(f"results/sweeps/{sweep}/*/*.run.json"))
    points = [f"{os.path.basename(os.path.dirname(r))}/{os.path.basename(r)[: -len('.run.json')]} {n(r[: -len('.run.json')] + '.parquet')}"
              for r in runs]
    print(f"sweep {sweep}: {len(points)} point(s) begun" + ("; " + ", ".join(points) if points else ""))
PY
  )
}

pending() {
  # Only the small outputs: trial tables, run records, summaries, figures, tuned files.
  cd "$MAIN"
  local paths=()
  for p in results docs dgbench/data/tuned dgbench/data/mc LEADERBOARD.md leaderboard.png; do
    [ -e "$p" ] && paths+=("$p")
  done
  # A run in progress (a leaderboard run, a sweep's point, a tuning cell) keeps its one-trial
  # parts packed into one (the store's pack is safe beside the writers). Parts stay out of git
  # (*.parts/ is ignored): only consolidated results belong in a commit, so a run cut by the end
  # of a session starts its unconsolidated trials over on a fresh clone.
  python - <<'PY' || echo "pending: packing the runs in progress failed (see above)" >&2
import glob
import sys
from pathlib import Path
from dgbench.results.store import PARTS_SUFFIX, ResultStore
for d in sorted(glob.glob(f"results/**/*{PARTS_SUFFIX}", recursive=True)):  # leaderboard, sweep and tuning runs
    d = Path(d)
    try:  # one store that cannot be packed does not keep the others from being listed
        ResultStore(d.parent.parent, d.parent.name, d.name[: -len(PARTS_SUFFIX)]).pack()
    except Exception as e:  # noqa: BLE001
        print(f"pending: could not pack {d}: {type(e).__name__}: {e}", file=sys.stderr)
PY
  local changed
  changed=$(git status --porcelain --untracked-files=all -- "${paths[@]}")
  if [ -z "$changed" ]; then echo "nothing to commit in $MAIN"; return 0; fi
  echo "outputs to commit in $MAIN (git status):"
  echo "$changed"
  # The folders that changed (results/<setup>, results/training/mc_l, docs, ...), for the message.
  local what
  what=$(echo "$changed" | cut -c4- | awk -F/ '{
      k = ($1 == "dgbench" || ($1 == "results" && ($2 == "training" || $2 == "tuning" || $2 == "sweeps"))) ? 3 : 2
      s = $1; for (i = 2; i <= k && i < NF; i++) s = s "/" $i; print s }' | sort -u | paste -sd, - | sed 's/,/, /g')
  echo "to commit them:"
  printf '  git -C %q add --' "$MAIN"; printf ' %q' "${paths[@]}"; echo
  printf '  git -C %q commit -m %q\n' "$MAIN" "Campaign outputs so far: $what ($(date -u +%H:%M) UTC; benchmarks/campaign.sh)"
}

for step in "$@"; do
  case "$step" in
    pending) (pending) ;;
    status) status ;;
    grid|refine|bo|table|obstacles|params|score|train_tl|train_t|train_l|export|mc_table) echo "== $step ($(date -u +%H:%M) UTC)"; "step_$step" ;;
    *) echo "unknown step $step" >&2; exit 2 ;;
  esac
done
