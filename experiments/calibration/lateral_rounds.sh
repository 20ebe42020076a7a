#!/usr/bin/env bash
# The US-101 drivers refitted with the lateral constant-velocity error scored (issue 32): the
# installed presets (behaviour-15min.json) met US-101 7:50-8:05's longitudinal, speed-change and
# lane-change goals but not the lateral one (-34 / -37 % against the real 1.32 m; goal 30 %), and
# their objective did not score it. Here the US-101 behaviour term also scores it (--lateral), on
# positions smoothed over 1 s on both sides:
#   1. US-101 7:50-8:05: its preset held but for the lane-change eagerness (lcSpeedGain), the
#      lateral imperfection (lcSigma) and the lane-change duration, searched;
#   1b. its validation on seeds 13 and 14 (no search used them, nor any round of
#      behaviour-15min.json, nor the calibration report's 11 and 12): its two best trials, the
#      preset the best mean among those within 15 % of the real section figures;
#   2. US-101 8:05-8:20 and 8:20-8:35: their presets with the validated 7:50-8:05 drivers, each
#      with its bottleneck speed and one faster (more lane changes slow the section), then their
#      validation on seeds 13 and 14; the I-80 periods keep their validation of behaviour-15min.json.
# Record: experiments/calibration/behaviour-lateral.json, started from a copy of the installed
# round log, its US-101 behaviour terms scored against all of the subset's real rows (the target
# before US101_MEASURED_SHARE: a validation under the current target refuses its rounds;
# heldout_rounds.sh is the refit against the first half of each period's time). Resumable: a step whose round is recorded is skipped, an unfinished round resumes from
# its journal.
#   bash experiments/calibration/lateral_rounds.sh   (from the repository root, .venv set up)
set -euo pipefail
cd "$(dirname "$0")/../.."
. experiments/calibration/lib.sh  # S, OUT, CAL; has PERIOD SEED, validated FILE PERIOD [K...], params FILE PERIOD validation|best [-K...]
ALL=$OUT/behaviour-lateral.json
INSTALLED=$OUT/behaviour-15min.json
COMMON="--macro $S/macro --subset $S/us101_subset_metric.csv.gz --behaviour --lateral --out $ALL --search-seeds 0,1
  --seed 50 --batch 2 --minutes 15 --workers 2"
FROM=""
[ -e $ALL ] || FROM=--from-presets
DRV="lc_speed_gain lc_sigma lane_change_duration_s"
has us101:0750-0805 50 || $CAL search $COMMON $FROM --periods us101:0750-0805 --trials 8 \
  --fix "$(params $INSTALLED us101:0750-0805 validation -lc_speed_gain -lc_sigma -lane_change_duration_s)" \
  --box lc_speed_gain=2.5:5,lc_sigma=0.5:0.9,lane_change_duration_s=3:6 \
  --start lc_speed_gain=2.521,lc_sigma=0.758,lane_change_duration_s=5 \
  --start lc_speed_gain=4,lc_sigma=0.758,lane_change_duration_s=5 \
  --start lc_speed_gain=3.5,lc_sigma=0.9,lane_change_duration_s=4
# 1b. 7:50-8:05's preset validated before the later periods take its drivers: its two best on
#     seeds 13 and 14, the best mean among those within 15 % of the real section figures
$CAL validate --best 2 --macro $S/macro --subset $S/us101_subset_metric.csv.gz --out $ALL --within 15 --seeds 13,14 \
  --minutes 15 --workers 2 --periods us101:0750-0805
NEW=$(validated $ALL us101:0750-0805 $DRV)
for P in 0805-0820:bottleneck_speed_mps=14:bottleneck_speed_mps=15.5 \
         0820-0835:bottleneck_speed_mps=12.635:bottleneck_speed_mps=14; do
  IFS=: read -r PER A B <<<"$P"
  has us101:$PER 50 || $CAL search $COMMON --periods us101:$PER --trials 0 --fix "$NEW" \
    --start "$(params $INSTALLED us101:$PER validation -bottleneck_speed_mps $(printf -- '-%s ' $DRV)),$A" \
    --start "$(params $INSTALLED us101:$PER validation -bottleneck_speed_mps $(printf -- '-%s ' $DRV)),$B"
done
$CAL validate --best 2 --macro $S/macro --subset $S/us101_subset_metric.csv.gz --out $ALL --within 15 --seeds 13,14 \
  --minutes 15 --workers 2 --periods us101:0805-0820,us101:0820-0835
