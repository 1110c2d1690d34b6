#!/usr/bin/env bash
# The first hour on an offline GPU host, in one call: from the source tree with a wheelhouse beside it
# (python scripts/wheelhouse.py build wheels --python 3.12 --have host-pip-list.txt, made where there is network),
#   bash scripts/device_hour.sh
# installs magjax offline into $OUT/site (the host's environment untouched), checks magjax's API names against the
# host's JAX (scripts/api_audit.py), runs python -m scripts.bench device within
# $BUDGET seconds (its rows are written as each phase ends), then the inner-loop tests (pytest -m "not slow", on
# the CPU of the host's own JAX) for at most $TEST_BUDGET seconds. Everything lands in $OUT. CHECK_ARGS=--tiny: the
# dry run on a CPU (the tiny configs).
set -uo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-device_out}
WHEELS=${WHEELS:-wheels}
BUDGET=${BUDGET:-360}
TEST_BUDGET=${TEST_BUDGET:-180}
PY=${PYTHON:-python3}
OUT=$(mkdir -p "$OUT" && cd "$OUT" && pwd)
if ! "$PY" scripts/wheelhouse.py install "$WHEELS" --target "$OUT/site" > "$OUT/install.log" 2>&1; then
    echo "device_hour: the offline install failed (the last lines of $OUT/install.log):" >&2
    tail -3 "$OUT/install.log" >&2
    exit 2
fi
export PYTHONPATH="$OUT/site${PYTHONPATH:+:$PYTHONPATH}"
"$PY" -c "import jax, magjax; print('jax', jax.__version__, jax.devices())" | tee "$OUT/versions.txt"
"$PY" scripts/api_audit.py --out "$OUT/api_audit.md" > /dev/null 2>&1; echo "api_audit exit $?" | tee -a "$OUT/versions.txt"
"$PY" -m scripts.bench device --budget "$BUDGET" ${CHECK_ARGS:-} --out "$OUT/device_check.md" --json "$OUT/device_check.json" \
    > "$OUT/device_check.log" 2>&1
echo "device_check exit $?" >> "$OUT/device_check.log"
timeout "$TEST_BUDGET" "$PY" -m pytest -m "not slow" -q -p no:cacheprovider --durations=0 > "$OUT/tests.log" 2>&1
echo "tests exit $? (124: cut at ${TEST_BUDGET} s)" >> "$OUT/tests.log"
tail -1 "$OUT/device_check.log"; tail -3 "$OUT/tests.log"
