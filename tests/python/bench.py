"""Rows per second: the Python package's read_session against `flexlab replay` on the
same session (the CLI binary of the same build profile; best of N runs each).

    target/python-venv/bin/python tests/python/bench.py [SESSION] [--runs N]
"""

import argparse
import os
import pathlib
import subprocess
import tempfile
import time

import flexlab

ROOT = pathlib.Path(__file__).resolve().parents[2]


def best(f, runs):
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        f()
        times.append(time.perf_counter() - t0)
    return min(times)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("session", nargs="?", default=str(ROOT / "datasets/lab/excite.mcap"))
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--bin", default=os.environ.get("FLEXLAB_BIN", str(ROOT / "target/debug/flexlab")))
    a = ap.parse_args()
    rows = flexlab.read_session(a.session).num_rows
    py = best(lambda: flexlab.read_session(a.session), a.runs)
    cli = best(lambda: subprocess.run([a.bin, "replay", a.session, "--quiet"], check=True), a.runs)
    with tempfile.TemporaryDirectory() as d:
        cli_out = best(
            lambda: subprocess.run(
                [a.bin, "replay", a.session, "--quiet", "--force", "--out", d], check=True
            ),
            a.runs,
        )
    print(f"session {a.session}: {rows} rows, best of {a.runs}")
    print(f"python read_session          {py:8.3f} s  {rows / py:12.0f} rows/s")
    print(f"flexlab replay               {cli:8.3f} s  {rows / cli:12.0f} rows/s  (python/cli {py / cli:.2f})")
    print(f"flexlab replay --out (files) {cli_out:8.3f} s  {rows / cli_out:12.0f} rows/s")


if __name__ == "__main__":
    main()
