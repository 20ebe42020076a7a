#!/usr/bin/env bash
# The behaviour-calibration rounds (issue 32), one resumable step after another: a rerun skips
# the periods a results file already holds and resumes an Optuna round from its journal (the
# journal lies beside the results file, both committed, so a later session goes on).
#   bash experiments/calibration/behaviour_rounds.sh   (from the repository root, .venv set up)
set -euo pipefail
cd "$(dirname "$0")/../.."
. experiments/calibration/lib.sh  # S, OUT, CAL; has PERIOD SEED
# 1. US-101 7:50-8:05 (239 real vehicles in the subset): demand, bottleneck and the drivers'
#    behaviour together, two seeds per candidate, the preset and two screened behaviours first
US_FIX=lc_strategic=2.875,tau_sd=0.553,min_gap_m=1.0,lc_impatience=1,lc_cooperative=0.3
US_PRESET=main_vph=8144.737,onramp_vph=184.203,bottleneck_lanes=5,bottleneck_speed_mps=14.936,tau_s=1.498,offramp_share=0.022
nice $CAL search --macro $S/macro --subset $S/us101_subset_metric.csv.gz --behaviour --out $OUT/us101-0750-0805.json \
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
nice $CAL search --macro $S/macro --pairs $S/i80_0400-0415_carfollowing_pairs.parquet --behaviour --out $OUT/i80-0400-0415.json \
  --periods i80:0400-0415 --search-seeds 0,1 --seed 32 --trials 20 --batch 2 --minutes 5 --workers 2 \
  --fix tau_sd=0.553,min_gap_m=1.0,hov_share=0,$LC \
  --start $I80_PRESET,awareness=0.1,error_noise=0.3 --start $I80_PRESET,awareness=0.15,error_noise=0.2
# 3. The fits that become the presets, in one results file (behaviour.json) so that validate and
#    install see all six periods. I-80 4:00-4:15: step 2's three best as starts, then a narrow search.
ALL=$OUT/behaviour.json
best() {  # best [K] of a period in a results file: "k=v,..." (the keys given, or all)
  .venv/bin/python - "$@" <<'PY'
import json, sys
f, period, *keys = sys.argv[1:]
entry = json.load(open(f))["periods"][period]
print(",".join(f"{k}={v}" for k, v in entry["best"]["params"].items() if not keys or k in keys))
PY
}
top() {  # top N of a period's trials in a results file: one "k=v,..." per line
  .venv/bin/python - "$@" <<'PY'
import json, sys
f, period, n = sys.argv[1:]
trials = [t for r in json.load(open(f))["periods"][period]["rounds"] for t in r["trials"]]
for t in sorted(trials, key=lambda t: t["objective"])[:int(n)]:
    print(",".join(f"{k}={v}" for k, v in t["params"].items()))
PY
}
mapfile -t I80_TOP < <(top $OUT/i80-0400-0415.json i80:0400-0415 3)
has i80:0400-0415 33 || nice $CAL search --macro $S/macro --pairs $S/i80_0400-0415_carfollowing_pairs.parquet --behaviour --out $ALL \
  --periods i80:0400-0415 --search-seeds 0,1 --seed 33 --trials 6 --batch 2 --minutes 5 --workers 2 \
  --fix tau_sd=0.553,min_gap_m=1.0,hov_share=0,$LC \
  --box bottleneck_speed_mps=6:13,tau_s=1.2:1.8,awareness=0.12:0.3,error_noise=0.2:0.35,lc_sigma=0.3:0.6,main_vph_factor=0.95:1.15 \
  --start "${I80_TOP[0]}" --start "${I80_TOP[1]}" --start "${I80_TOP[2]}"
# 4. US-101 7:50-8:05: the behaviour held at step 1's best; demand, bottleneck and T refitted (step 1's
#    best carries 15 % too little flow)
US_BEH=$(best $OUT/us101-0750-0805.json us101:0750-0805 awareness error_noise lc_speed_gain lc_assertive \
  lc_speed_gain_right lc_keep_right lane_change_duration_s lc_sigma lc_strategic tau_sd min_gap_m lc_impatience lc_cooperative)
has us101:0750-0805 34 || nice $CAL search --macro $S/macro --subset $S/us101_subset_metric.csv.gz --behaviour --out $ALL \
  --periods us101:0750-0805 --search-seeds 0,1 --seed 34 --trials 12 --batch 2 --minutes 5 --workers 2 \
  --fix $US_BEH --box main_vph_factor=1.0:1.35,bottleneck_speed_mps=13:26,tau_s=1.1:1.7 \
  --start "$(best $OUT/us101-0750-0805.json us101:0750-0805 main_vph onramp_vph bottleneck_lanes bottleneck_speed_mps tau_s offramp_share)" \
  --start main_vph=9000,onramp_vph=184.203,bottleneck_lanes=5,bottleneck_speed_mps=18,tau_s=1.4,offramp_share=0.022
# 5. US-101 8:05-8:20 and 8:20-8:35: the behaviour held at step 4's fit, demand and bottleneck fitted
#    (their behaviour scored against the three periods' subset pooled)
US_BEH=$(best $ALL us101:0750-0805 awareness error_noise lc_speed_gain lc_assertive lc_speed_gain_right lc_keep_right \
  lane_change_duration_s lc_sigma lc_strategic tau_sd min_gap_m lc_impatience lc_cooperative)
for P in 0805-0820:main_vph=9051.684,onramp_vph=230.752,bottleneck_lanes=5,bottleneck_speed_mps=12.389,tau_s=1.484,offramp_share=0.037 \
         0820-0835:main_vph=9317.177,onramp_vph=249.369,bottleneck_lanes=5,bottleneck_speed_mps=12.635,tau_s=1.414,offramp_share=0.036; do
  has us101:${P%%:*} 35 || nice $CAL search --macro $S/macro --subset $S/us101_subset_metric.csv.gz --behaviour --out $ALL \
    --periods us101:${P%%:*} --search-seeds 0,1 --seed 35 --trials 4 --batch 2 --minutes 5 --workers 2 \
    --fix $US_BEH --start "${P#*:}"
done
# 6. I-80 5:00-5:15 and 5:15-5:30: the behaviour held at step 3's fit, demand and bottleneck fitted
I80_BEH=$(best $ALL i80:0400-0415 awareness error_noise lc_sigma tau_sd min_gap_m lc_speed_gain lc_assertive \
  lc_speed_gain_right lc_keep_right lane_change_duration_s lc_impatience lc_cooperative)
for P in 0500-0515:main_vph=8666.367,onramp_vph=775.668,bottleneck_lanes=6,bottleneck_speed_mps=8.635,tau_s=1.819,hov_share=0 \
         0515-0530:main_vph=8715.59,onramp_vph=1178.085,bottleneck_lanes=6,bottleneck_speed_mps=8.414,tau_s=1.819,hov_share=0.098; do
  has i80:${P%%:*} 36 || nice $CAL search --macro $S/macro --out $ALL --periods i80:${P%%:*} --search-seeds 0,1 --seed 36 --trials 4 --batch 2 \
    --minutes 5 --workers 2 --fix $I80_BEH --start "${P#*:}"
done
# 6b. The four later periods again, in a narrower box: steps 5 and 6 left them too fast (the
#    drivers of steps 3-4 carry less flow through the same bottleneck, so the demand queues at the
#    entrance instead of congesting the section); the bottleneck as in their presets, its speed
#    lower, T near the fits
for P in us101:0805-0820:main_vph=9051.684,onramp_vph=230.752,bottleneck_lanes=5,bottleneck_speed_mps=10,tau_s=1.484,offramp_share=0.037 \
         us101:0820-0835:main_vph=9317.177,onramp_vph=249.369,bottleneck_lanes=5,bottleneck_speed_mps=9.5,tau_s=1.414,offramp_share=0.036; do
  Q=${P#*:}
  has us101:${Q%%:*} 37 || nice $CAL search --macro $S/macro --subset $S/us101_subset_metric.csv.gz --behaviour --out $ALL \
    --periods us101:${Q%%:*} --search-seeds 0,1 --seed 37 --trials 5 --batch 2 --minutes 5 --workers 2 \
    --fix $US_BEH --box bottleneck_lanes_below_mainline=0:0,bottleneck_speed_mps=6:12,tau_s=1.3:1.7,main_vph_factor=0.95:1.25 \
    --start "${Q#*:}"
done
for P in 0500-0515:main_vph=8666.367,onramp_vph=775.668,bottleneck_lanes=6,bottleneck_speed_mps=6.5,tau_s=1.819,hov_share=0 \
         0515-0530:main_vph=8715.59,onramp_vph=1178.085,bottleneck_lanes=6,bottleneck_speed_mps=6.3,tau_s=1.819,hov_share=0.098; do
  has i80:${P%%:*} 37 || nice $CAL search --macro $S/macro --out $ALL --periods i80:${P%%:*} --search-seeds 0,1 --seed 37 --trials 5 --batch 2 \
    --minutes 5 --workers 2 --fix $I80_BEH \
    --box bottleneck_lanes_below_mainline=0:0,bottleneck_speed_mps=4:8,tau_s=1.3:1.9,main_vph_factor=0.95:1.25 --start "${P#*:}"
done
# 7. Validation on seeds no search used: each period's two best rerun for 15 minutes on seeds 6 and 7;
#    the preset is the best mean among those within 15 % of the real speed, flow and density on every seed
nice $CAL validate --best 2 --macro $S/macro --pairs $S/i80_0400-0415_carfollowing_pairs.parquet \
  --subset $S/us101_subset_metric.csv.gz --out $ALL --within 15 --seeds 6,7 --minutes 15 --workers 2
