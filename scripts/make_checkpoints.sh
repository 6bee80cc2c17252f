#!/usr/bin/env bash
# Rebuild the shipped compact-VLA checkpoints (vla/checkpoints/*_10hz.pt) from scratch on a CPU machine,
# with the settings and seeds that made them: record scripted demonstrations through the live services
# (selfvla record: the scripted operator as planner and corrector, the recorder a bus observer; random training
# placements; the dataset build drops any that fall in the held-out cells), build the paper's datasets,
# train each role. Resumable: rerun it and finished recordings are kept.
# Usage: scripts/make_checkpoints.sh [WORKDIR]   (default .cache/checkpoints-work)
set -euo pipefail
cd "$(dirname "$0")/.."
W="${1:-.cache/checkpoints-work}"
B=.venv/bin
# Cells recording in parallel, one process each (the recordings are the same for any number).
CELLS="${CELLS:-2}"
export MUJOCO_GL="${MUJOCO_GL:-egl}"

# approach-only demonstrations (all the planner dataset needs), DART-style noise 2 mm per step; the
# *_kick ones add up to two 5 mm / 2 deg kicks within 2 cm of the goal, corrected by the operator
$B/selfvla record --task ram --episodes 260 --placements random --noise-mm 2 --stop-after approach --seed 1 --out "$W/raw/ram_approach" --cells "$CELLS"
KICKS="--kick-mm 5 --kick-deg 2 --kick-probability 0.3"
$B/selfvla record --task cpu --episodes 300 --placements random --noise-mm 2 $KICKS --stop-after approach --seed 11 --out "$W/raw/cpu_kick" --cells "$CELLS"
$B/selfvla record --task ram --episodes 200 --placements random --noise-mm 2 $KICKS --stop-after approach --seed 11 --out "$W/raw/ram_kick" --cells "$CELLS"
# ...and yaw-heavy kicks (4 mm / 6 deg), so the last degrees are corrected too
YAW_KICKS="--kick-mm 4 --kick-deg 6 --kick-probability 0.4"
$B/selfvla record --task cpu --episodes 150 --placements random --noise-mm 2 $YAW_KICKS --stop-after approach --seed 21 --out "$W/raw/cpu_yawkick" --cells "$CELLS"
$B/selfvla record --task ram --episodes 150 --placements random --noise-mm 2 $YAW_KICKS --stop-after approach --seed 21 --out "$W/raw/ram_yawkick" --cells "$CELLS"
# ...and yaw noise with a slow final turn (6 deg/s in the last 2 cm), so a yaw error near the goal is
# seen over several frames while it is corrected (3 mm / 8 deg kicks); only the 10 Hz planner learns
# from these, so they are recorded at 10 Hz (a third of the rendering)
FINE_YAW="--noise-mm 2 --noise-deg 0.5 --fine-deg-per-s 6 --kick-mm 3 --kick-deg 8 --kick-probability 0.5 --obs-hz 10"
$B/selfvla record --task ram --episodes 250 --placements random $FINE_YAW --stop-after approach --seed 51 --out "$W/raw/ram_fineyaw" --cells "$CELLS"
$B/selfvla record --task cpu --episodes 150 --placements random $FINE_YAW --stop-after approach --seed 52 --out "$W/raw/cpu_fineyaw" --cells "$CELLS"
$B/selfvla record --task ram --episodes 110 --placements random $FINE_YAW --stop-after approach --seed 53 --out "$W/raw/ram_fineyaw2" --cells "$CELLS"
# full demonstrations, half with an induced grasp failure and its correction
$B/selfvla record --task ram --episodes 40 --placements random --noise-mm 1 --failure-share 0.5 --seed 3 --out "$W/raw/ram_full" --cells "$CELLS"
$B/selfvla record --task cpu --episodes 16 --placements random --noise-mm 1 --failure-share 0.5 --seed 3 --out "$W/raw/cpu_full" --cells "$CELLS"

$B/selfvla dataset build --raw "$W"/raw/ram_approach "$W"/raw/{cpu,ram}_kick "$W"/raw/{cpu,ram}_yawkick "$W"/raw/{ram,cpu}_full \
    "$W"/raw/{ram,cpu}_fineyaw "$W"/raw/ram_fineyaw2 --kinds planner --hz 10 --out "$W/built"
# the end-to-end baseline's own demonstrations: whole episodes whose approach is recorded like the
# planner's (2 mm noise, kicks) and half of which fail and are corrected like the corrector's, so the
# baseline learns from what the planner and the corrector learn from; only those that ended with the part
# placed are kept, each ending with the stop action (the baseline's own end of an episode)
$B/selfvla record --task ram --episodes 60 --placements random --noise-mm 2 $KICKS --failure-share 0.5 --failure-kind mixed --seed 301 --out "$W/raw/ram_e2e" --cells "$CELLS"
$B/selfvla record --task cpu --episodes 60 --placements random --noise-mm 2 $KICKS --failure-share 0.5 --failure-kind mixed --seed 302 --out "$W/raw/cpu_e2e" --cells "$CELLS"
$B/selfvla dataset build --raw "$W"/raw/{ram,cpu}_e2e --kinds e2e --out "$W/built"
# corrections of drawn carry failures (services/common/carry_failure.py: pushes in the lift, transport or
# descent, slips in the lift) and pick-up failures, observations at 10 Hz, ending at the corrector's stop
# token; the 10 Hz corrector learns from these alone (998 segments). Recorded in sessions 15-16: the first
# four and ram_carry2 with the Menagerie finger servo, ram_carry3 with the 2F-85's own drive, all with the
# 2 ms control period; rerun, they record with the code as it is.
CARRY="--placements random --noise-mm 1 --failure-share 1 --stop-after correction --obs-hz 10"
$B/selfvla record --task ram --episodes 100 $CARRY --failure-kind carry --seed 311 --out "$W/raw/ram_carry" --cells "$CELLS"
$B/selfvla record --task cpu --episodes 80 $CARRY --failure-kind carry --seed 312 --out "$W/raw/cpu_carry" --cells "$CELLS"
$B/selfvla record --task ram --episodes 30 $CARRY --failure-kind pickup --seed 313 --out "$W/raw/ram_pickup" --cells "$CELLS"
$B/selfvla record --task cpu --episodes 30 $CARRY --failure-kind pickup --seed 314 --out "$W/raw/cpu_pickup" --cells "$CELLS"
$B/selfvla record --task ram --episodes 178 $CARRY --failure-kind carry --seed 321 --out "$W/raw/ram_carry2" --cells "$CELLS"
$B/selfvla record --task ram --episodes 353 $CARRY --failure-kind carry --seed 331 --out "$W/raw/ram_carry3" --cells "$CELLS"
$B/selfvla dataset build --raw "$W"/raw/ram_carry{,2,3} "$W"/raw/cpu_carry "$W"/raw/{ram,cpu}_pickup --kinds corrector --hz 10 --out "$W/built"

$B/selfvla train --role planner --hz 10 --data "$W/built/planner_10hz" --steps 5000 --threads 2 --seed 0 --image-size 96 \
    --wrist-crop 0.5 0.64 0.42 --out vla/checkpoints/planner_10hz.pt
$B/selfvla train --role corrector --hz 10 --data "$W/built/corrector_10hz" --steps 4000 --threads 2 --seed 0 --image-size 96 \
    --wrist-crop 0.5 0.64 0.42 --out vla/checkpoints/corrector_10hz.pt
# the budget the planner and the corrector had together when it was trained (5000 + 3000 steps), their
# views (96x96 + wrist crop)
$B/selfvla train --role e2e --hz 10 --data "$W/built/e2e_10hz" --steps 8000 --threads 2 --seed 0 --image-size 96 \
    --wrist-crop 0.5 0.64 0.42 --out vla/checkpoints/e2e_10hz.pt

# 30 Hz: the recordings before the fine-yaw ones, at the recording rate (the 30 Hz planner at 64x64
# images, two views: three times the frames; not retrained with the fine-yaw data and the wrist crop)
$B/selfvla dataset build --raw "$W"/raw/ram_approach "$W"/raw/{cpu,ram}_kick "$W"/raw/{cpu,ram}_yawkick "$W"/raw/{ram,cpu}_full --kinds planner --hz 30 --out "$W/built"
$B/selfvla dataset build --raw "$W"/raw/{ram,cpu}_full --kinds corrector --hz 30 --out "$W/built"
$B/selfvla train --role planner --hz 30 --data "$W/built/planner_30hz" --steps 4000 --threads 2 --seed 0 --out vla/checkpoints/planner_30hz.pt
$B/selfvla train --role corrector --hz 30 --data "$W/built/corrector_30hz" --steps 1200 --threads 1 --seed 0 --out vla/checkpoints/corrector_30hz.pt
# the 30 Hz planner's and corrector's budget (4000 + 1200 steps) and views (64x64, two cameras)
$B/selfvla train --role e2e --hz 30 --data "$W/built/e2e_30hz" --steps 5200 --threads 2 --seed 0 --out vla/checkpoints/e2e_30hz.pt

# the paper's out-of-distribution finding: a planner trained on the 8 fixed placements only
$B/selfvla record --task cpu --episodes 80 --placements paper8 --noise-mm 2 $KICKS --stop-after approach --seed 41 --out "$W/raw/cpu_paper8" --cells "$CELLS"
$B/selfvla record --task ram --episodes 80 --placements paper8 --noise-mm 2 $KICKS --stop-after approach --seed 41 --out "$W/raw/ram_paper8" --cells "$CELLS"
$B/selfvla dataset build --raw "$W"/raw/{cpu,ram}_paper8 --kinds planner --hz 10 --out "$W/built_paper8"
$B/selfvla train --role planner --hz 10 --data "$W/built_paper8/planner_10hz" --steps 2000 --threads 1 --seed 0 --image-size 96 --out vla/checkpoints/planner_paper8_10hz.pt
