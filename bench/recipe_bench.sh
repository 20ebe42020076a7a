#!/usr/bin/env bash
# Validation error per training second (issue 34): the standard preset's recipe against cheaper
# ones, for the adapted GCN-Transformer and the Transformer at the standard size, on the
# cross-city study's standard data (simulated I-80 4:00-4:15 -> simulated US-101 7:50-8:05).
# `study sweep` trains each trial like a source+target cell, keeps every epoch's training seconds
# and writes, in runs/cross-city-standard/sweep/sweep.md, the seconds each trial takes to the best
# validation RMSE Average of the preset's recipe (same model, size and seed) and their ratio.
# Resumable (each trial is a unit). One trial at a time (--workers 1: a second trial beside it would
# share the CPU and skew the seconds), on an otherwise idle machine: the ratios are wall time.
#   bash bench/recipe_bench.sh   (from the repository root, .venv set up)
set -euo pipefail
cd "$(dirname "$0")/.."
T=""
for M in gcn_transformer_da transformer; do
  for R in 1e-3:cosine 1e-3:cosine:tf=1 2e-3:cosine:b=256:prec=bf16 2e-3:cosine:tf=1:prec=bf16 3e-3:cosine:ep=3; do
    T="$T${T:+,}$M:d64:$R"
  done
done
.venv/bin/study sweep cross-city --preset standard --trials "$T" --workers 1
