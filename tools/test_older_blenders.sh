#!/usr/bin/env bash
# The bpy tests with Blender 4.2 LTS and 4.5 LTS (`make test`, after the bpy 5.0 suite), the two
# sessions side by side (one core each); each one's output is printed whole when both are done.
# Exit status 0 only when both pass.
set -u
cd "$(dirname "$0")/.."
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
for v in 42 45; do
  ( ".venv$v/bin/python" -m pytest -q --basetemp="$work/tmp$v" tests/blender \
      > "$work/$v.log" 2>&1; echo $? > "$work/$v.rc" ) &
done
wait
status=0
for v in 42 45; do
  echo "== bpy ${v:0:1}.${v:1}: .venv$v/bin/python -m pytest -q tests/blender"
  cat "$work/$v.log"
  [ "$(cat "$work/$v.rc")" = 0 ] || status=1
done
exit $status
