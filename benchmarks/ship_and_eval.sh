#!/usr/bin/env bash
# Once a meta-controller's training ends: ship its checkpoint, evaluate it, rescore.
#
#   nohup benchmarks/ship_and_eval.sh VARIANT EPISODES > ship_VARIANT.log 2>&1 &
#
# Start it beside the training (`benchmarks/campaign.sh train_<variant>`). It waits while
# `dgbench train mc --variant VARIANT` runs, and refuses to ship a checkpoint with fewer than
# EPISODES episodes (a training stopped early resumes, and this is started again beside it).
# It commits nothing: where main must commit something before the next step can use it, it prints
# what and how, and stops; run it again after the commit and it goes on from there. In order:
#   1. the training's outputs committed (results/training/mc_VARIANT);
#   2. the export (`campaign.sh export` from a worktree of main's HEAD; the checkpoint lands in main),
#      then its checkpoint committed (dgbench/data/mc/VARIANT.zip);
#   3. the evaluation (`campaign.sh mc_table score`, 2,000 trials x 4 setups) from a worktree of
#      main's HEAD made now, so that its code and the checkpoint it loads are those committed.
# MAIN (the main checkout) defaults to the first worktree git lists; worktrees go under WT
# (default: a folder wt beside MAIN).
set -euo pipefail
V=${1:?variant: tl, t or l}
N=${2:?episodes the training must have reached}
MAIN=${MAIN:-$(git worktree list --porcelain | awk 'NR == 1 { print $2 }')}
WT=${WT:-$(dirname "$(realpath "$MAIN")")/wt}
TRAINING="results/training/mc_$V"
CKPT="$TRAINING/seed_0/checkpoint.zip"
SHIPPED="dgbench/data/mc/$V.zip"
SETUPS=${MC_SETUPS:-cluttered_household blocks_7_9 blocks_3_6 household}  # the longest first

uncommitted() { [ -n "$(git -C "$MAIN" status --porcelain --untracked-files=all -- "$1")" ]; }
ask_commit() {  # path, message: print how to commit it, and stop
  echo "commit in $MAIN, then run this again:"
  printf '  git -C %q add -- %q\n' "$MAIN" "$1"
  printf '  git -C %q commit -m %q -- %q\n' "$MAIN" "$2" "$1"
  exit 3
}
committed_at() { local t; t=$(git -C "$MAIN" log -1 --format=%ct -- "$1"); echo "${t:-0}"; }  # 0: never committed
fresh() {  # a detached worktree of main's HEAD at $WT/$1
  git -C "$MAIN" worktree remove --force "$WT/$1" 2>/dev/null || true
  git -C "$MAIN" worktree add -q --detach "$WT/$1" HEAD
}

sleep 30  # the training's python starts after campaign.sh
while pgrep -f "train mc --variant $V " > /dev/null; do sleep 10; done
n=$(cd "$MAIN" && python -c "from dgbench.learning.mc_train import read_meta; print(read_meta('$CKPT')['episodes'])")
if [ "$n" -lt "$N" ]; then echo "mc_$V's training stopped at $n episodes, not $N: not shipping" >&2; exit 1; fi
echo "mc_$V's training ended at $n episodes"

if uncommitted "$TRAINING"; then ask_commit "$TRAINING" "mc_$V: its training ended at $n episodes (checkpoint, log, curve)"; fi
if ! uncommitted "$SHIPPED" && [ "$(committed_at "$SHIPPED")" -lt "$(committed_at "$TRAINING")" ]; then
  fresh export  # not exported since the training's commit: export now (into main)
  (cd "$WT/export" && MC_VARIANTS=$V bash benchmarks/campaign.sh export)
fi
if uncommitted "$SHIPPED"; then
  ask_commit "$SHIPPED" "mc_$V shipped: the final checkpoint of its $n-episode training (dgbench train export-mc)"
fi

fresh mc
cd "$WT/mc" && MC_AGENTS=mc_$V MC_SETUPS=$SETUPS bash benchmarks/campaign.sh mc_table score pending
