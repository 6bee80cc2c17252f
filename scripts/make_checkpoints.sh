#!/usr/bin/env bash
# Rebuild the shipped compact-VLA checkpoints (vla/checkpoints/*_10hz.pt) from scratch on a CPU machine,
# with the settings and seeds that made them: record scripted demonstrations (random training
# placements; the dataset build drops any that fall in the held-out cells), build the paper's datasets,
# train each role. Resumable: rerun it and finished recordings are kept.
# Usage: scripts/make_checkpoints.sh [WORKDIR]   (default .cache/checkpoints-work)
set -euo pipefail
cd "$(dirname "$0")/.."
W="${1:-.cache/checkpoints-work}"
B=.venv/bin
export MUJOCO_GL="${MUJOCO_GL:-egl}"

# approach-only demonstrations (all the planner dataset needs), DART-style noise 2 mm per step; the
# *_kick ones add up to two 5 mm / 2 deg kicks within 2 cm of the goal, corrected by the operator
$B/selfvla record --task ram --episodes 260 --placements random --noise-mm 2 --stop-after approach --seed 1 --out "$W/raw/ram_approach"
KICKS="--kick-mm 5 --kick-deg 2 --kick-probability 0.3"
$B/selfvla record --task cpu --episodes 300 --placements random --noise-mm 2 $KICKS --stop-after approach --seed 11 --out "$W/raw/cpu_kick"
$B/selfvla record --task ram --episodes 200 --placements random --noise-mm 2 $KICKS --stop-after approach --seed 11 --out "$W/raw/ram_kick"
# ...and yaw-heavy kicks (4 mm / 6 deg), so the last degrees are corrected too
YAW_KICKS="--kick-mm 4 --kick-deg 6 --kick-probability 0.4"
$B/selfvla record --task cpu --episodes 150 --placements random --noise-mm 2 $YAW_KICKS --stop-after approach --seed 21 --out "$W/raw/cpu_yawkick"
$B/selfvla record --task ram --episodes 150 --placements random --noise-mm 2 $YAW_KICKS --stop-after approach --seed 21 --out "$W/raw/ram_yawkick"
# full demonstrations, half with an induced grasp failure and its correction
$B/selfvla record --task ram --episodes 40 --placements random --noise-mm 1 --failure-share 0.5 --seed 3 --out "$W/raw/ram_full"
$B/selfvla record --task cpu --episodes 16 --placements random --noise-mm 1 --failure-share 0.5 --seed 3 --out "$W/raw/cpu_full"

APPROACHES=("$W"/raw/ram_approach "$W"/raw/{cpu,ram}_kick "$W"/raw/{cpu,ram}_yawkick "$W"/raw/{ram,cpu}_full)
$B/selfvla dataset build --raw "${APPROACHES[@]}" --kinds planner --hz 10 --out "$W/built0"
$B/selfvla dataset build --raw "$W"/raw/{ram,cpu}_full --kinds corrector e2e --hz 10 --out "$W/built"

# round 0: the planner from the operator's demonstrations alone
$B/selfvla train --role planner --hz 10 --data "$W/built0/planner_10hz" --steps 4000 --threads 2 --seed 0 --image-size 96 --out "$W/planner_round0_10hz.pt"
# expert takeovers (HG-DAgger): round 0 approaches, the operator takes over at its stop token or after
# 2-12 s, and only the operator's correction is recorded
$B/selfvla record --task ram --episodes 800 --placements random --stop-after approach --seed 31 --takeover "$W/planner_round0_10hz.pt" --out "$W/raw/ram_takeover"
$B/selfvla record --task cpu --episodes 400 --placements random --stop-after approach --seed 31 --takeover "$W/planner_round0_10hz.pt" --out "$W/raw/cpu_takeover"
$B/selfvla dataset build --raw "${APPROACHES[@]}" "$W"/raw/{ram,cpu}_takeover --kinds planner --hz 10 --out "$W/built"
$B/selfvla train --role planner --hz 10 --data "$W/built/planner_10hz" --steps 4000 --threads 2 --seed 0 --image-size 96 --out vla/checkpoints/planner_10hz.pt
$B/selfvla train --role corrector --hz 10 --data "$W/built/corrector_10hz" --steps 1200 --threads 1 --seed 0 --out vla/checkpoints/corrector_10hz.pt
$B/selfvla train --role e2e --hz 10 --data "$W/built/e2e_10hz" --steps 1200 --threads 1 --seed 0 --out vla/checkpoints/e2e_10hz.pt
