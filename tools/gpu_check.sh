#!/bin/bash
# Usage: tools/gpu_check.sh [ITERATIONS]     (env: PYTHON=python, SMOKE_UNTIL=6000, OUT=a temp folder)
# On a machine with a CUDA GPU: runs the same work on `--device cuda` and on `--device cpu` in one
# go and prints both, so the two can be compared on the same machine and in the same time window:
#   1. the smoke config (configs/smoke.toml) trained to SMOKE_UNTIL env steps: wall seconds and
#      the last evaluation (win rate, TD loss) of each;
#   2. `mcrr bench train --config configs/M-collisions.toml --iterations ITERATIONS` (default 10):
#      env steps/s, seconds per update and per collection of each.
# The results of the two devices agree up to float rounding (CUDA kernels sum in another order),
# not bit for bit; a CPU run with --device cpu is bit-identical to one without the flag
# (tests/test_device.py).
# This script has not been run on a GPU by the code that ships it: the development machine has
# no CUDA. Run it where one is, and report its figures with the GPU's name it prints.
set -euo pipefail
cd "$(dirname "$0")/.."
iterations=${1:-10}
python=${PYTHON:-python}
until_steps=${SMOKE_UNTIL:-6000}
out=${OUT:-$(mktemp -d -t mcrr-gpu-check-XXXXXX)}
mcrr() { PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH} "$python" -m mcrr_core.cli "$@"; }

"$python" - <<'PY' || exit 1
import sys
import torch
if not torch.cuda.is_available():
    sys.exit(f"tools/gpu_check.sh: CUDA is not available (torch {torch.__version__}); run it on a GPU machine")
print(f"torch {torch.__version__}, CUDA {torch.version.cuda}, GPU {torch.cuda.get_device_name(0)}")
PY
echo "output under $out"

last_eval() {      # the last evaluation of a run folder, one line
  "$python" - "$1" <<'PY'
import json, sys
r = [json.loads(line) for line in open(f"{sys.argv[1]}/metrics.jsonl")][-1]
wins = ", ".join(f"{t} {e['win_rate']:.3f}" for t, e in r["eval"].items())
print(f"env steps {r['env_steps']:,}, updates {r['updates']}, win rate {wins}, td_loss {r['losses'].get('td_loss', float('nan')):.5f}")
PY
}

echo "== 1. smoke config to $until_steps env steps"
for device in cuda cpu; do
  start=$(date +%s%N)
  mcrr train --config configs/smoke.toml --out "$out/smoke-$device" --until "$until_steps" --device "$device" \
    > "$out/smoke-$device.log" 2>&1 || { echo "smoke on $device failed:"; tail -n 20 "$out/smoke-$device.log"; exit 1; }
  ms=$(( ($(date +%s%N) - start) / 1000000 ))
  printf '%-5s %5d.%03d s  %s\n' "$device" $((ms / 1000)) $((ms % 1000)) "$(last_eval "$out/smoke-$device")"
done

echo "== 2. mcrr bench train --config configs/M-collisions.toml --iterations $iterations"
for device in cuda cpu; do
  echo "-- --device $device"
  mcrr bench train --config configs/M-collisions.toml --iterations "$iterations" --device "$device"
done
