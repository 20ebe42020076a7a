#!/usr/bin/env bash
# The behaviour fits at the recorded period's length (issue 32): behaviour_rounds.sh searched with
# 5-minute runs, and its validation at 15 minutes found the I-80 periods' section slower and denser
# than the real (the drivers' perception errors let congestion grow through the quarter-hour).
# Every round here runs 15 minutes, so a results file of one run length becomes the presets:
#   - US-101, the three periods: their validated fits of behaviour.json as the only candidates;
#   - I-80, the three periods: the behaviour held at I-80 4:00-4:15's validated fit, demand,
#     bottleneck and T searched;
#   - then validation on seeds 6 and 7.
# Resumable: a step whose round is recorded is skipped, an unfinished round resumes from its journal.
#   bash experiments/calibration/behaviour_rounds_15min.sh   (from the repository root, .venv set up)
set -euo pipefail
cd "$(dirname "$0")/../.."
S=../shared/ngsim
OUT=experiments/calibration
CAL=".venv/bin/calibrate"
ALL=$OUT/behaviour-15min.json
. experiments/calibration/lib.sh  # has PERIOD SEED
validated() {  # validated FILE PERIOD [K...]: a period's validated preset, "k=v,..." (the keys given, or all)
  .venv/bin/python - "$@" <<'PY'
import json, sys
f, period, *keys = sys.argv[1:]
p = json.load(open(f))["periods"][period]["validation"]["best"]["params"]
print(",".join(f"{k}={v}" for k, v in p.items() if not keys or k in keys))
PY
}
# 1. I-80: the behaviour of 4:00-4:15's validated fit held
I80_BEH=$(validated $OUT/behaviour.json i80:0400-0415 awareness error_noise lc_sigma tau_sd min_gap_m lc_speed_gain \
  lc_assertive lc_speed_gain_right lc_keep_right lane_change_duration_s lc_impatience lc_cooperative)
BOX=bottleneck_lanes_below_mainline=0:0,bottleneck_speed_mps=6:18,tau_s=1.3:2.0,main_vph_factor=0.85:1.15
has i80:0400-0415 40 || nice $CAL search --macro $S/macro --pairs $S/i80_0400-0415_carfollowing_pairs.parquet \
  --behaviour --out $ALL --periods i80:0400-0415 --search-seeds 0,1 --seed 40 --trials 8 --batch 2 --minutes 15 \
  --workers 2 --fix $I80_BEH,hov_share=0 --box $BOX \
  --start main_vph=9094.941,onramp_vph=884.335,bottleneck_lanes=6,bottleneck_speed_mps=14,tau_s=1.659
for P in 0500-0515:main_vph=8666.367,onramp_vph=775.668,bottleneck_lanes=6,bottleneck_speed_mps=9,tau_s=1.819,hov_share=0 \
         0515-0530:main_vph=8715.59,onramp_vph=1178.085,bottleneck_lanes=6,bottleneck_speed_mps=9,tau_s=1.819,hov_share=0.098; do
  has i80:${P%%:*} 40 || nice $CAL search --macro $S/macro --out $ALL --periods i80:${P%%:*} --search-seeds 0,1 \
    --seed 40 --trials 8 --batch 2 --minutes 15 --workers 2 --fix $I80_BEH --box $BOX --start "${P#*:}"
done
# 2. US-101: each period's validated fit of behaviour.json, rerun at 15 minutes on the search seeds
for P in 0750-0805 0805-0820 0820-0835; do
  has us101:$P 40 || nice $CAL search --macro $S/macro --subset $S/us101_subset_metric.csv.gz --behaviour --out $ALL \
    --periods us101:$P --search-seeds 0,1 --seed 40 --trials 0 --batch 2 --minutes 15 --workers 2 \
    --start "$(validated $OUT/behaviour.json us101:$P)"
done
# 3. Validation on seeds no search used: each period's two best on seeds 6 and 7, 15 minutes; the
#    preset is the best mean among those within 15 % of the real speed, flow and density on every seed
nice $CAL validate --best 2 --macro $S/macro --pairs $S/i80_0400-0415_carfollowing_pairs.parquet \
  --subset $S/us101_subset_metric.csv.gz --out $ALL --within 15 --seeds 6,7 --minutes 15 --workers 2
