#!/usr/bin/env bash
# The behaviour-calibration rounds (issue 32), one resumable step after another: a rerun skips
# the periods a results file already holds and resumes an Optuna round from its journal (the
# journal lies beside the results file, both committed, so a later session goes on).
#   bash experiments/calibration/behaviour_rounds.sh   (from the repository root, .venv set up)
set -euo pipefail
cd "$(dirname "$0")/../.."
S=../shared/ngsim
OUT=experiments/calibration
CAL=".venv/bin/calibrate"
# 1. US-101 7:50-8:05 (239 real vehicles in the subset): demand, bottleneck and the drivers'
#    behaviour together, two seeds per candidate, the preset and two screened behaviours first
US_FIX=lc_strategic=2.875,tau_sd=0.553,min_gap_m=1.0,lc_impatience=1,lc_cooperative=0.3
US_PRESET=main_vph=8144.737,onramp_vph=184.203,bottleneck_lanes=5,bottleneck_speed_mps=14.936,tau_s=1.498,offramp_share=0.022
nice $CAL --macro $S/macro --subset $S/us101_subset_metric.csv.gz --behaviour --out $OUT/us101-0750-0805.json \
  --periods us101:0750-0805 --search-seeds 0,1 --seed 32 --trials 22 --batch 2 --minutes 5 --workers 2 \
  --fix $US_FIX \
  --start $US_PRESET,awareness=0.3,error_noise=0.2,lc_speed_gain=5,lc_assertive=3,lc_keep_right=0,lc_speed_gain_right=0.5,lane_change_duration_s=5 \
  --start $US_PRESET,awareness=0.2,error_noise=0.4,lc_speed_gain=5,lc_assertive=3,lc_keep_right=0,lc_speed_gain_right=1,lane_change_duration_s=6
# 2. I-80 4:00-4:15 (142 real followers in the pairs, lanes 1-3: no lane changes there): demand,
#    bottleneck and the perception errors, the lane-change terms held at US-101's fit
I80_PRESET=main_vph=9358.732,onramp_vph=833.816,bottleneck_lanes=6,bottleneck_speed_mps=13.28,tau_s=1.819
LC=$(.venv/bin/python - <<'PY'
import json
best = json.load(open("experiments/calibration/us101-0750-0805.json"))["periods"]["us101:0750-0805"]["best"]["params"]
keys = ("lc_speed_gain", "lc_assertive", "lc_speed_gain_right", "lc_keep_right", "lane_change_duration_s", "lc_impatience",
        "lc_cooperative")
print(",".join(f"{k}={best[k]}" for k in keys))
PY
)
nice $CAL --macro $S/macro --pairs $S/i80_0400-0415_carfollowing_pairs.parquet --behaviour --out $OUT/i80-0400-0415.json \
  --periods i80:0400-0415 --search-seeds 0,1 --seed 32 --trials 20 --batch 2 --minutes 5 --workers 2 \
  --fix tau_sd=0.553,min_gap_m=1.0,hov_share=0,$LC \
  --start $I80_PRESET,awareness=0.1,error_noise=0.3 --start $I80_PRESET,awareness=0.15,error_noise=0.2
