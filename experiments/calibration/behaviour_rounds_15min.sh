#!/usr/bin/env bash
# The behaviour fits at the recorded period's length (issue 32): behaviour_rounds.sh searched with
# 5-minute runs, and its validation at 15 minutes found the I-80 periods' section slower and denser
# than the real (the drivers' perception errors let congestion grow through the quarter-hour).
# Every round here runs 15 minutes, so a results file of one run length becomes the presets:
#   - I-80, the three periods: the behaviour held at I-80 4:00-4:15's validated fit, demand,
#     bottleneck and T searched;
#   - US-101 7:50-8:05: its validated fit held but for the lane-change eagerness (lcSpeedGain),
#     searched (its validation counted 26-44 % too many lane changes per vehicle-km);
#   - US-101 8:05-8:20: its validated fit with 7:50-8:05's eagerness, then with its bottleneck
#     speed raised; 8:20-8:35: the same drivers, its bottleneck speed, demand and T searched;
#   - then validation on seeds 6 and 7.
# Resumable: a step whose round is recorded is skipped, an unfinished round resumes from its journal.
#   bash experiments/calibration/behaviour_rounds_15min.sh   (from the repository root, .venv set up)
set -euo pipefail
cd "$(dirname "$0")/../.."
. experiments/calibration/lib.sh  # S, OUT, CAL; has PERIOD SEED, validated FILE PERIOD [K...], params FILE PERIOD validation|best [-K...]
ALL=$OUT/behaviour-15min.json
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
# 2. US-101. 7:50-8:05: its validated fit of behaviour.json held but for the lane-change eagerness
#    (lcSpeedGain), searched below the fit's 5 (its validation counted 26-44 % more lane changes
#    per vehicle-km than the real); 8:05-8:20: its validated fit rerun with 7:50-8:05's eagerness;
#    8:20-8:35 (its validated fit 17 % slow and 15 % dense at 15 minutes): the same drivers, the
#    bottleneck speed searched between that fit's and 8:05-8:20's
has us101:0750-0805 40 || nice $CAL search --macro $S/macro --subset $S/us101_subset_metric.csv.gz --behaviour --out $ALL \
  --periods us101:0750-0805 --search-seeds 0,1 --seed 40 --trials 6 --batch 2 --minutes 15 --workers 2 \
  --fix "$(params $OUT/behaviour.json us101:0750-0805 validation -lc_speed_gain)" --box lc_speed_gain=2.5:5 \
  --start lc_speed_gain=5 --start lc_speed_gain=4 --start lc_speed_gain=3.5
LCG=$(params $ALL us101:0750-0805 best | tr ',' '\n' | grep '^lc_speed_gain=')
has us101:0805-0820 40 || nice $CAL search --macro $S/macro --subset $S/us101_subset_metric.csv.gz --behaviour --out $ALL \
  --periods us101:0805-0820 --search-seeds 0,1 --seed 40 --trials 0 --batch 2 --minutes 15 --workers 2 \
  --start "$(params $OUT/behaviour.json us101:0805-0820 validation -lc_speed_gain),$LCG"
US_BEH_KEYS="awareness error_noise lc_assertive lc_speed_gain_right lc_keep_right lane_change_duration_s
  lc_sigma lc_strategic tau_sd min_gap_m lc_impatience lc_cooperative"
has us101:0820-0835 40 || nice $CAL search --macro $S/macro --subset $S/us101_subset_metric.csv.gz --behaviour --out $ALL \
  --periods us101:0820-0835 --search-seeds 0,1 --seed 40 --trials 6 --batch 2 --minutes 15 --workers 2 \
  --fix "$(validated $OUT/behaviour.json us101:0820-0835 $US_BEH_KEYS),$LCG" \
  --box bottleneck_lanes_below_mainline=0:0,bottleneck_speed_mps=9.5:13.5,tau_s=1.3:1.6,main_vph_factor=0.9:1.1 \
  --start main_vph=9317.177,onramp_vph=249.369,bottleneck_lanes=5,bottleneck_speed_mps=11,tau_s=1.414,offramp_share=0.036 \
  --start main_vph=9317.177,onramp_vph=249.369,bottleneck_lanes=5,bottleneck_speed_mps=12,tau_s=1.414,offramp_share=0.036
# 2b. US-101 8:05-8:20 again: with 7:50-8:05's lower eagerness its validated fit ran 11-14 % slow on
#     the search seeds; its bottleneck speed raised (two starts)
has us101:0805-0820 41 || nice $CAL search --macro $S/macro --subset $S/us101_subset_metric.csv.gz --behaviour --out $ALL \
  --periods us101:0805-0820 --search-seeds 0,1 --seed 41 --trials 0 --batch 2 --minutes 15 --workers 2 \
  --start "$(params $OUT/behaviour.json us101:0805-0820 validation -lc_speed_gain -bottleneck_speed_mps),$LCG,bottleneck_speed_mps=14" \
  --start "$(params $OUT/behaviour.json us101:0805-0820 validation -lc_speed_gain -bottleneck_speed_mps),$LCG,bottleneck_speed_mps=15.5"
# 3. Validation on seeds no search used: each period's two best on seeds 6 and 7, 15 minutes; the
#    preset is the best mean among those within 15 % of the real speed, flow and density on every seed
nice $CAL validate --best 2 --macro $S/macro --pairs $S/i80_0400-0415_carfollowing_pairs.parquet \
  --subset $S/us101_subset_metric.csv.gz --out $ALL --within 15 --seeds 6,7 --minutes 15 --workers 2
