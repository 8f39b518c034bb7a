#!/usr/bin/env bash
# Runs the whole test suite: prepares the Python oracles and clients (numpy, scipy, python-control, pyarrow, DuckDB) in a
# virtual environment once, then `cargo test --workspace` (with this script's arguments), then
# the test of `disperse query` built with `--features query` (DataFusion) in a target directory
# of its own, so that the feature build does not invalidate the default one. An oracle that
# cannot run fails its test; nothing is skipped.
set -euo pipefail
cd "$(dirname "$0")/.."
venv="${DISPERSE_VENV:-$HOME/.cache/disperse/venv}"
req=tests/oracles/requirements.txt
stamp="$venv/.requirements"
if [ ! -x "$venv/bin/python" ] || ! cmp -s "$req" "$stamp"; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install --quiet --disable-pip-version-check -r "$req"
  cp "$req" "$stamp"
fi
export DISPERSE_PYTHON="$venv/bin/python"
"$DISPERSE_PYTHON" -c "import numpy, scipy, control, pyarrow, duckdb; print('oracles: numpy', numpy.__version__, 'scipy', scipy.__version__, 'control', control.__version__, 'pyarrow', pyarrow.__version__, 'duckdb', duckdb.__version__)"
cargo test --workspace "$@"
CARGO_TARGET_DIR="${DISPERSE_QUERY_TARGET_DIR:-${CARGO_TARGET_DIR:-target}-query}" \
  cargo test --features query --test query_cli
