#!/usr/bin/env bash
# The converged adaptation studies (issue 33), on the installed presets: sim-to-real (simulated
# US-101 7:50-8:05 -> the real NGSIM US-101 subset) and cross-city (simulated I-80 4:00-4:15 ->
# simulated US-101 7:50-8:05), at labelled 0, 0.1 and 1, the GCN-Transformer with and without
# adaptation beside constant velocity, three seeds, each cell trained until the best validation
# Average of the last half of its evaluations is not 1 % below the first half's (at least 20
# evaluations; the `converged` preset). Resumable cell by cell and mid-cell: a rerun picks up where
# a stopped one ended (runs/ on the same machine), and on a fresh machine copies in the finished
# cells of the committed stores (results/*-converged-half) whose keys equal its own, so commit
# results/ before a session ends.
#   bash experiments/studies/converged.sh   (from the repository root, .venv set up)
# The simulated runs are kept in runs/sim-cache, shared by the study scripts (a run is reused
# only where its settings' key matches).
set -euo pipefail
cd "$(dirname "$0")/../.."
S=../shared/ngsim
STUDY=".venv/bin/study"
MODELS=const_vel,gcn_transformer,gcn_transformer_da
nice $STUDY sim-to-real --preset converged --models $MODELS --seeds 0,1,2 --labelled-target 0,0.1,1 \
  --ngsim $S/us101_subset_metric.csv.gz --workers 2 --no-progress --cache runs/sim-cache \
  --out runs/sim-to-real-converged-half --store results/sim-to-real-converged-half
nice $STUDY cross-city --preset converged --models $MODELS --seeds 0,1,2 --labelled-target 0,0.1,1 \
  --workers 2 --no-progress --cache runs/sim-cache --out runs/cross-city-converged-half --store results/cross-city-converged-half
