#!/bin/bash
# Usage: tools/snapshot_run.sh NAME
# Copies a running (or stopped) run's state, runs/NAME/{resume,model,best,metrics.jsonl}, into
# training-state/NAME and commits it, so that the run can be resumed on another machine
# (docs/cli.md, "Long runs"). training-state/ holds only runs in progress: a finished run leaves
# its checkpoint in checkpoints/ and its state is removed. Files already in training-state/NAME
# that the run does not have are kept.
# The copy is built beside the target and swapped in, so an interrupted snapshot loses nothing.
set -euo pipefail
shopt -s nullglob
cd "$(dirname "$0")/.."
name=${1:?usage: tools/snapshot_run.sh NAME (a directory under runs/)}
[ -d "runs/$name" ] || { echo "runs/$name: no such run directory" >&2; exit 1; }
target=training-state/$name
staging=$target.tmp
rm -rf "$staging"; mkdir -p "$staging"
for f in resume model best metrics.jsonl; do
  [ -e "runs/$name/$f" ] && cp -r "runs/$name/$f" "$staging/"
done
for f in "$target"/*; do
  [ -e "$staging/$(basename "$f")" ] || cp -r "$f" "$staging/"
done
rm -rf "$target"; mv "$staging" "$target"
steps=$(tail -n 1 "$target/metrics.jsonl" | python3 -c "import json, sys; print(json.load(sys.stdin).get('env_steps', '?'))")
git add -A "$target"
if git diff --cached --quiet -- "$target"; then
  echo "$target: unchanged since the last snapshot ($steps env steps)"
else
  git commit -qm "$target: snapshot of the running run at $steps env steps" -- "$target"
  echo "committed $target at $steps env steps"
fi
