# Helpers of the behaviour-round scripts (sourced from the repository root; $ALL is the script's
# results file): the real material, the records' folder and the command, then the helpers.
S=../shared/ngsim
OUT=experiments/calibration
CAL=".venv/bin/calibrate"
has() {  # has PERIOD SEED: $ALL holds a round of that search seed for the period (a rerun of a
  # step skips it: the same command is another round once the file holds the site's other fits,
  # which a round takes as starting candidates)
  .venv/bin/python - "$ALL" "$@" <<'PY'
import json, pathlib, sys
f, period, seed = sys.argv[1:]
p = pathlib.Path(f)
entry = json.loads(p.read_text())["periods"].get(period, {}) if p.exists() else {}
sys.exit(0 if any(r["seed"] == int(seed) for r in entry.get("rounds", [])) else 1)
PY
}
validated() {  # validated FILE PERIOD [K...]: a period's validated preset, "k=v,..." (the keys given, or all)
  .venv/bin/python - "$@" <<'PY'
import json, sys
f, period, *keys = sys.argv[1:]
p = json.load(open(f))["periods"][period]["validation"]["best"]["params"]
print(",".join(f"{k}={v}" for k, v in p.items() if not keys or k in keys))
PY
}
params() {  # params FILE PERIOD validation|best [-K...]: a period's preset "k=v,...", the keys given with - left out
  .venv/bin/python - "$@" <<'PY'
import json, sys
f, period, which, *drop = sys.argv[1:]
e = json.load(open(f))["periods"][period]
p = (e["validation"]["best"] if which == "validation" else e["best"])["params"]
print(",".join(f"{k}={v}" for k, v in p.items() if "-" + k not in drop))
PY
}
