#!/usr/bin/env bash
# The Python package from a clean venv: `pip install ./python` (maturin, dev profile, the
# workspace's target/ and its compiled dependencies), then python/tests/ against the
# `flexlab` binary of the same tree (target/debug/flexlab, built here if missing).
set -euo pipefail
cd "$(dirname "$0")/../.."
export CARGO_INCREMENTAL=0
venv=target/python-venv
rm -rf "$venv"
python3 -m venv "$venv"
"$venv/bin/pip" install -q --disable-pip-version-check pytest==9.2.0 pyarrow==26.0.1 polars==2.2.0 numpy \
  pandas==3.1.2
"$venv/bin/pip" install -q --disable-pip-version-check ./python
cargo build --locked -q -p flexlab
FLEXLAB_BIN="$PWD/target/debug/flexlab" "$venv/bin/python" -m pytest -q python/tests
echo "== docs/python.md's example, as written"
doc=target/python-doc
rm -rf "$doc" && mkdir -p "$doc" && ln -s ../../datasets "$doc/datasets"
(cd "$doc" && FLEXLAB_BIN="$OLDPWD/target/debug/flexlab" "$OLDPWD/$venv/bin/python" -c "$("$OLDPWD/.ci/readme-block" python-use)")
