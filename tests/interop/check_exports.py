#!/usr/bin/env python3
"""Read one replay's exports with independent readers and check they agree:
the MAT-file with scipy.io.loadmat (every column a double column vector, `mode` coded as
its row in the char matrix `mode_names`; the struct `units`), the CSV with pandas (header `name [unit]`), the Parquet file with pyarrow
(the units in the Arrow schema's metadata). Usage:
check_exports.py --csv F.csv [--mat F.mat] [--parquet F.parquet]"""
import argparse
import json
import math

import pandas as pd

ap = argparse.ArgumentParser()
ap.add_argument("--csv", required=True)
ap.add_argument("--mat")
ap.add_argument("--parquet")
a = ap.parse_args()

csv = pd.read_csv(a.csv)
names, units = [], {}
for h in csv.columns:
    name, _, unit = h.partition(" [")
    names.append(name)
    units[name] = unit.rstrip("]")
    assert not (unit and name.endswith("_" + unit.rstrip("]"))), f"{h}: the unit twice"
csv.columns = names
rows = len(csv)
print(f"csv: {rows} rows, {len(names)} columns")

if a.parquet:
    import pyarrow.parquet as pq

    schema = pq.read_schema(a.parquet)
    got = json.loads(schema.metadata[b"flexlab.units"])
    assert got == units, (got, units)
    kv = pq.ParquetFile(a.parquet).metadata.metadata
    assert json.loads(kv[b"flexlab.units"]) == units
    t = pq.read_table(a.parquet)
    assert t.column_names == names, (t.column_names, names)
    assert t.num_rows == rows
    print("parquet: units in the Arrow schema and the file metadata")

if a.mat:
    from scipy.io import loadmat

    m = loadmat(a.mat)
    want = names
    got = [k for k in m if not k.startswith("__")]
    assert got == want + ["mode_names", "units"], got
    labels = [str(x).rstrip() for x in m["mode_names"]]
    modes = csv["mode"].fillna("")
    for i in range(rows):
        label = labels[int(m["mode"][i, 0]) - 1]
        assert label == modes.iloc[i], (i, label, modes.iloc[i])
    for n in [n for n in want if n != "mode"]:
        v = m[n]
        assert v.dtype == "float64" and v.shape == (rows, 1), (n, v.dtype, v.shape)
        col = csv[n]
        for i in range(rows):
            x, c = float(v[i, 0]), col.iloc[i]
            if isinstance(c, (bool,)) or str(c) in ("True", "False"):
                c = 1.0 if str(c) == "True" else 0.0
            c = float("nan") if pd.isna(c) else float(c)
            assert (math.isnan(x) and math.isnan(c)) or x == c, (n, i, x, c)
    u = loadmat(a.mat, simplify_cells=True)["units"]
    assert set(u) == set(want), set(u) ^ set(want)
    for n in want:
        s = u[n] if isinstance(u[n], str) else ""
        assert s == units[n], (n, u[n], units[n])
    print(f"mat: {len(want)} double columns of {rows} rows equal to the CSV (mode as one of "
          f"{labels}), units {u['time']!r} …")
print("exports: ok")
