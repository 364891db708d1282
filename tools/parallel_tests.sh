#!/usr/bin/env bash
# Run pytest sessions side by side (`make test`: two at a time on a 2-core machine), each as
# "VENV:PATHS" (e.g. ".venv42:tests/blender"), each with its own temporary folder; each one's
# output is printed whole, in the order given, once all are done.  Exit status 0 only when all
# pass.
set -u
cd "$(dirname "$0")/.."
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
i=0
for session in "$@"; do
  venv=${session%%:*}; paths=${session#*:}
  # shellcheck disable=SC2086  # (paths: space-separated on purpose)
  ( "$venv/bin/python" -m pytest -q --basetemp="$work/tmp$i" $paths \
      > "$work/$i.log" 2>&1; echo $? > "$work/$i.rc" ) &
  i=$((i + 1))
done
wait
status=0
i=0
for session in "$@"; do
  echo "== ${session%%:*}/bin/python -m pytest -q ${session#*:}"
  cat "$work/$i.log"
  [ "$(cat "$work/$i.rc")" = 0 ] || status=1
  i=$((i + 1))
done
exit $status
