#!/usr/bin/env bash
# Once a meta-controller's training ends: commit it, ship its checkpoint, evaluate it, rescore.
#
#   MAIN=/work/main nohup benchmarks/ship_and_eval.sh VARIANT EPISODES > ship_VARIANT.log 2>&1 &
#
# Start it beside the training (`benchmarks/campaign.sh train_<variant>`). It waits while
# `dgbench train mc --variant VARIANT` runs, and refuses to ship a checkpoint with fewer than
# EPISODES episodes (a training stopped early resumes, and this is started again beside it).
# The export runs from a worktree made after the training's commit, and the evaluation
# (`campaign.sh mc_table score`, 2,000 trials x 4 setups) from one made after the export's, so
# that each step's code and inputs are those committed on main. Worktrees go under $WT.
set -euo pipefail
V=${1:?variant: tl, t or l}
N=${2:?episodes the training must have reached}
MAIN=${MAIN:?set MAIN to the main checkout}
WT=${WT:-$(dirname "$(realpath "$MAIN")")/wt}
CKPT="results/training/mc_$V/seed_0/checkpoint.zip"
SETUPS=${MC_SETUPS:-cluttered_household blocks_7_9 blocks_3_6 household}  # the longest first

sleep 30  # the training's python starts after campaign.sh
while pgrep -f "train mc --variant $V " > /dev/null; do sleep 10; done
n=$(cd "$MAIN" && python -c "from dgbench.learning.mc_train import read_meta; print(read_meta('$CKPT')['episodes'])")
if [ "$n" -lt "$N" ]; then echo "mc_$V's training stopped at $n episodes, not $N: not shipping" >&2; exit 1; fi
echo "mc_$V's training ended $(date -u +%T) at $n episodes"

fresh() {  # a detached worktree of main's HEAD at $WT/$1
  git -C "$MAIN" worktree remove --force "$WT/$1" 2>/dev/null || true
  git -C "$MAIN" worktree add -q --detach "$WT/$1" HEAD
}
git -C "$MAIN" add -- "results/training/mc_$V"
git -C "$MAIN" diff --cached --quiet -- "results/training/mc_$V" || \
  git -C "$MAIN" commit -q -m "mc_$V: its training ended at $n episodes (checkpoint, log, curve)" -- "results/training/mc_$V"
fresh export
(cd "$WT/export" && MC_VARIANTS=$V bash benchmarks/campaign.sh export)
git -C "$MAIN" add -- "dgbench/data/mc/$V.zip"
git -C "$MAIN" commit -q -m "mc_$V shipped: the final checkpoint of its $n-episode training (dgbench train export-mc)" -- "dgbench/data/mc/$V.zip"
fresh mc
cd "$WT/mc" && MC_AGENTS=mc_$V MC_SETUPS=$SETUPS bash benchmarks/campaign.sh mc_table score
