#!/usr/bin/env bash
# The sim-to-real standard study on the installed presets (issue 32's rerun): simulated US-101
# 7:50-8:05 -> the real NGSIM US-101 subset, labelled 1, the GCN-Transformer with and without
# adaptation beside constant velocity, three seeds, with the thinned source (as few simulated
# vehicles per scene as the real) and the noisy source (its positions observed with NGSIM's
# tracking noise). Resumable cell by cell (runs/ on the same machine, or the
# committed store's finished cells whose keys equal its own).
#   bash experiments/studies/sim_to_real_standard.sh NAME   (from the repository root, .venv set up)
# NAME names the run folder runs/NAME and the store results/NAME.
# The simulated runs are kept in runs/sim-cache, shared by the study scripts (a run is reused
# only where its settings' key matches).
set -euo pipefail
cd "$(dirname "$0")/../.."
NAME=${1:?usage: sim_to_real_standard.sh NAME}
nice .venv/bin/study sim-to-real --preset standard --models const_vel,gcn_transformer,gcn_transformer_da --seeds 0,1,2 \
  --labelled-target 1 --ngsim ../shared/ngsim/us101_subset_metric.csv.gz --thin-source --noisy-source --workers 2 --no-progress --cache runs/sim-cache \
  --out runs/$NAME --store results/$NAME
