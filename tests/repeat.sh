#!/bin/sh
# Run the README's test command N times in a row from the repository root; stop at the first failure.
#
#     tests/repeat.sh N [pytest args...]     e.g. tests/repeat.sh 10 tests/integration/test_node.py
#
# Prints "passed K/N" at the end and exits non-zero if a run failed (with that run's exit code).
set -u
if [ "$#" -lt 1 ] || ! [ "$1" -ge 1 ] 2>/dev/null; then
    echo "usage: tests/repeat.sh N [pytest args...]   (N >= 1 runs of .venv/bin/python -m pytest -q ...)" >&2
    exit 2
fi
n=$1
shift
cd "$(dirname "$0")/.." || exit 2
k=0
while [ "$k" -lt "$n" ]; do
    echo "== run $((k + 1))/$n: .venv/bin/python -m pytest -q $*"
    .venv/bin/python -m pytest -q "$@"
    rc=$?
    if [ "$rc" -ne 0 ]; then
        echo "passed $k/$n (run $((k + 1)) failed with exit code $rc)"
        exit "$rc"
    fi
    k=$((k + 1))
done
echo "passed $k/$n"
