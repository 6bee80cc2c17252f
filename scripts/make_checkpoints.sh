#!/usr/bin/env bash
# Rebuild the shipped compact-VLA checkpoints (vla/checkpoints/*.pt) from scratch on a CPU machine:
# record scripted demonstrations, build the paper's datasets, train every role at 10 and 30 Hz.
# Usage: scripts/make_checkpoints.sh [WORKDIR]   (default .cache/checkpoints-work; resumable: rerun it)
set -euo pipefail
cd "$(dirname "$0")/.."
W="${1:-.cache/checkpoints-work}"
BIN=.venv/bin
export MUJOCO_GL="${MUJOCO_GL:-egl}"
APPROACH=${APPROACH:-300}   # approach-only demonstrations per task (random training placements)
PAPER8=${PAPER8:-48}        # approach-only demonstrations per task on the paper's 8 placements
FULL=${FULL:-40}            # full demonstrations per task, half with an induced grasp failure
STEPS=${STEPS:-3000}

for task in ram cpu; do
  $BIN/selfvla record --task $task --episodes "$APPROACH" --placements random --noise-mm 2 --stop-after approach \
    --seed 1 --out "$W/raw/${task}_approach"
  $BIN/selfvla record --task $task --episodes "$PAPER8" --placements paper8 --noise-mm 2 --stop-after approach \
    --seed 2 --out "$W/raw/${task}_paper8"
  $BIN/selfvla record --task $task --episodes "$FULL" --placements random --noise-mm 1 --failure-share 0.5 \
    --seed 3 --out "$W/raw/${task}_full"
done
$BIN/selfvla dataset build --raw "$W"/raw/{ram,cpu}_approach "$W"/raw/{ram,cpu}_full --kinds planner --out "$W/random"
$BIN/selfvla dataset build --raw "$W"/raw/{ram,cpu}_full --kinds corrector e2e --out "$W/random"
$BIN/selfvla dataset build --raw "$W"/raw/{ram,cpu}_paper8 --kinds planner --hz 10 --out "$W/paper8"

for hz in 10 30; do
  for role in planner corrector e2e; do
    $BIN/selfvla train --role $role --hz $hz --data "$W/random/${role}_${hz}hz" --steps "$STEPS" --seed 0 \
      --out vla/checkpoints/${role}_${hz}hz.pt
  done
done
$BIN/selfvla train --role planner --hz 10 --data "$W/paper8/planner_10hz" --steps "$STEPS" --seed 0 \
  --out vla/checkpoints/planner_paper8_10hz.pt
