#!/usr/bin/env bash
# The US-101 drivers refitted against the held-out behaviour target (issue 32): the US-101
# behaviour terms measure each period's real rows in the first half of its time less 8 s
# (gen.calibration.objective.US101_MEASURED_SHARE), since the sim-to-real study tests on the last
# half of 7:50-8:05. Every driver parameter a behaviour term fitted in the installed presets'
# rounds (behaviour-15min.json, behaviour-lateral.json) is searched again against it, so no row of
# that test block takes part in choosing the source's drivers (the starting values are those
# fits', the choice is by the held-out score alone):
#   1. US-101 7:50-8:05: the lane-change eagerness (lcSpeedGain), lateral imperfection (lcSigma)
#      and lane-change duration, with the lateral error scored (--lateral), as lateral_rounds.sh;
#   2. the same period: the driver-state device's awareness and error intensity, LC2013's
#      assertiveness, right-side speed gain and keep-right eagerness, the median headway T and
#      the bottleneck speed, step 1's lane-change terms held;
#   3. its validation on seeds 13 and 14 (no search used them, nor the calibration report's 11
#      and 12): its two best trials of both rounds, the preset the best mean among those within
#      15 % of the real section figures;
#   4. US-101 8:05-8:20 and 8:20-8:35: their presets with the validated 7:50-8:05 drivers, each at
#      its bottleneck speed and one faster, then their validation on seeds 13 and 14; the I-80
#      periods keep their validation of behaviour-15min.json (their target is all of the I-80
#      pairs, which no study tests on).
# Record: experiments/calibration/behaviour-heldout.json, started from a copy of the installed
# round log. Resumable: a step whose round is recorded is skipped, an unfinished round resumes from
# its journal.
#   bash experiments/calibration/heldout_rounds.sh   (from the repository root, .venv set up)
set -euo pipefail
cd "$(dirname "$0")/../.."
. experiments/calibration/lib.sh  # S, OUT, CAL; has PERIOD SEED, validated FILE PERIOD [K...], params FILE PERIOD validation|best [-K...]
ALL=$OUT/behaviour-heldout.json
FROM15=$OUT/behaviour-15min.json
LATERAL=$OUT/behaviour-lateral.json
C1="--macro $S/macro --subset $S/us101_subset_metric.csv.gz --behaviour --lateral --out $ALL --search-seeds 0,1"
C2="--batch 2 --minutes 15 --workers 2"
FROM=""
[ -e $ALL ] || FROM=--from-presets
LC="lc_speed_gain lc_sigma lane_change_duration_s"
LON="awareness error_noise lc_assertive lc_speed_gain_right lc_keep_right tau_s bottleneck_speed_mps"
has us101:0750-0805 51 || $CAL search $C1 --seed 51 $C2 $FROM --periods us101:0750-0805 --trials 8 \
  --fix "$(params $FROM15 us101:0750-0805 validation -lc_speed_gain -lc_sigma -lane_change_duration_s)" \
  --box lc_speed_gain=2.5:5,lc_sigma=0.5:0.9,lane_change_duration_s=3:6 \
  --start lc_speed_gain=2.521,lc_sigma=0.758,lane_change_duration_s=5 \
  --start lc_speed_gain=4,lc_sigma=0.758,lane_change_duration_s=5 \
  --start lc_speed_gain=3.5,lc_sigma=0.9,lane_change_duration_s=4
DEMAND="main_vph onramp_vph offramp_share"
has us101:0750-0805 52 || $CAL search $C1 --seed 52 $C2 --periods us101:0750-0805 --trials 10 \
  --fix "$(params $ALL us101:0750-0805 best $(printf -- '-%s ' $LON $DEMAND))" \
  --box awareness=0.1:1,error_noise=0.2:1,lc_assertive=0.5:5,lc_speed_gain_right=0.1:1,lc_keep_right=0:1,tau_s=1.1:1.9,bottleneck_speed_mps=14:22,main_vph_factor=1.05:1.25,onramp_vph_factor=0.1:0.5,offramp_share=0.02:0.15
$CAL validate --best 2 --macro $S/macro --subset $S/us101_subset_metric.csv.gz --out $ALL --within 15 --seeds 13,14 \
  --minutes 15 --workers 2 --periods us101:0750-0805
DRV="$LC awareness error_noise lc_assertive lc_speed_gain_right lc_keep_right"
NEW=$(validated $ALL us101:0750-0805 $DRV)
for P in 0805-0820:bottleneck_speed_mps=14:bottleneck_speed_mps=15.5 \
         0820-0835:bottleneck_speed_mps=12.635:bottleneck_speed_mps=14; do
  IFS=: read -r PER A B <<<"$P"
  has us101:$PER 51 || $CAL search $C1 --seed 51 $C2 --periods us101:$PER --trials 0 --fix "$NEW" \
    --start "$(params $LATERAL us101:$PER validation -bottleneck_speed_mps $(printf -- '-%s ' $DRV)),$A" \
    --start "$(params $LATERAL us101:$PER validation -bottleneck_speed_mps $(printf -- '-%s ' $DRV)),$B"
done
$CAL validate --best 2 --macro $S/macro --subset $S/us101_subset_metric.csv.gz --out $ALL --within 15 --seeds 13,14 \
  --minutes 15 --workers 2 --periods us101:0805-0820,us101:0820-0835
