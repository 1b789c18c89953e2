"""The Python package gives the `flexlab` command's figures bit for bit.

Each test runs the CLI binary (FLEXLAB_BIN, default target/debug/flexlab of the repository)
on the reference sessions in datasets/lab/ and the package on the same files, and compares:
the replay's report (`replay --json`) and rows (the Parquet file of `replay --out`, every
f64 compared as bits), the identification (`identify --json`, `params.toml` byte for byte),
`inspect --json`, and the error messages.
"""

import json
import os
import pathlib
import subprocess

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

import flexlab
from flexlab import _native

ROOT = pathlib.Path(__file__).resolve().parents[2]
LAB = ROOT / "datasets" / "lab"
BIN = os.environ.get("FLEXLAB_BIN", str(ROOT / "target" / "debug" / "flexlab"))
ID_RUNS = [LAB / f for f in ("actuator.mcap", "actuator-cal.mcap", "excite.mcap", "rigid-move.mcap")]


def cli(*args, check=True):
    r = subprocess.run([BIN, *map(str, args)], capture_output=True, text=True)
    if check and r.returncode != 0:
        raise AssertionError(f"flexlab {' '.join(map(str, args))}: {r.returncode}\n{r.stderr}")
    return r


def same_column(a: pa.ChunkedArray, b: pa.ChunkedArray, name: str):
    """Equal values, nulls in the same rows; floats compared as bits (NaN included)."""
    assert a.type == b.type, (name, a.type, b.type)
    a, b = a.combine_chunks(), b.combine_chunks()
    assert a.null_count == b.null_count, name
    assert a.is_null().equals(b.is_null()), name
    if pa.types.is_floating(a.type):
        x = a.fill_null(0.0).to_numpy(zero_copy_only=False).view(np.uint64)
        y = b.fill_null(0.0).to_numpy(zero_copy_only=False).view(np.uint64)
        diff = np.flatnonzero(x != y)
        assert diff.size == 0, f"{name}: first differing row {diff[:1]}"
    else:
        assert a.equals(b), name


@pytest.fixture(scope="module")
def cli_replay(tmp_path_factory):
    out = tmp_path_factory.mktemp("replay")
    r = cli("replay", LAB / "regulate.mcap", "--json", "--quiet", "--out", out)
    return json.loads(r.stdout), out


def test_replay_gives_the_clis_report_and_its_parquet_rows(cli_replay):
    jobs, out = cli_replay
    table, metrics = flexlab.replay(LAB / "regulate.mcap")
    assert metrics == jobs[0]
    assert metrics["report"]["summary"]["frames"] == table.num_rows > 1000
    parquet = pq.read_table(out / "regulate.parquet")
    assert table.column_names == parquet.column_names
    for name in parquet.column_names:
        same_column(table.column(name), parquet.column(name), name)
    assert table.schema.metadata[flexlab.UNITS_METADATA] == parquet.schema.metadata[b"flexlab.units"]
    units = json.loads(table.schema.metadata[flexlab.UNITS_METADATA])
    assert units["time"] == "s" and units["x3_hat"] == "m" and units["reaction_force_ref"] == "N"


def test_read_session_is_the_replays_table_for_pandas_and_polars(cli_replay):
    _, out = cli_replay
    table = flexlab.read_session(LAB / "regulate.mcap")
    parquet = pq.read_table(out / "regulate.parquet")
    assert table.num_rows == parquet.num_rows
    df = pl.from_arrow(table)
    assert df.columns == parquet.column_names
    assert df["index"].to_list() == parquet.column("index").to_pylist()
    # polars takes the PyCapsule stream itself, too.
    stream, _ = _native.replay(str(LAB / "regulate.mcap"), None, None, 1.0)
    direct = pl.DataFrame(stream)
    assert direct["x3_hat"].to_list() == df["x3_hat"].to_list()


def test_the_stream_shares_its_buffers_instead_of_copying():
    stream, _ = _native.replay(str(LAB / "regulate.mcap"), None, None, 1.0)
    a = pa.RecordBatchReader.from_stream(stream).read_all()
    b = pa.RecordBatchReader.from_stream(stream).read_all()
    col_a = a.column("x1_hat").chunk(0)
    col_b = b.column("x1_hat").chunk(0)
    # Two exports of one table: the same memory, not two copies.
    assert col_a.buffers()[1].address == col_b.buffers()[1].address
    assert len(stream) == a.num_rows


def test_replay_with_identified_parameters_and_an_observer_matches_the_cli(tmp_path):
    params = LAB / "params.toml"
    r = cli("replay", LAB / "track.mcap", "--params", params, "--observer", "encoder", "--json", "--quiet")
    _, metrics = flexlab.replay(LAB / "track.mcap", params=params, observer="encoder")
    assert metrics == json.loads(r.stdout)[0]
    assert metrics["report"]["params_source"] == "Designed"


def test_identify_gives_the_clis_parameters_with_sigma(tmp_path):
    r = cli("identify", *ID_RUNS, "--json", "-o", tmp_path / "cli.toml")
    got = flexlab.identify(ID_RUNS, out=tmp_path / "py.toml")
    assert got == json.loads(r.stdout)
    assert got["mass"]["sigma"] > 0 and got["kf"]["sigma"] > 0
    assert (tmp_path / "py.toml").read_bytes() == (tmp_path / "cli.toml").read_bytes()


def test_the_replays_warnings_are_the_clis():
    r = cli("replay", LAB / "excite.mcap", "--quiet")
    printed = [line[len("warning: "):] for line in r.stderr.splitlines() if line.startswith("warning: ")]
    assert printed, r.stderr
    with pytest.warns(flexlab.FlexlabWarning) as caught:
        flexlab.replay(LAB / "excite.mcap")
    assert [str(w.message) for w in caught] == printed


def test_inspect_gives_the_clis_summary():
    r = cli("inspect", LAB / "excite.mcap", "--json")
    assert flexlab.inspect(LAB / "excite.mcap") == json.loads(r.stdout)


@pytest.mark.parametrize(
    "py_call, cli_args",
    [
        (lambda p: flexlab.replay(p), ["replay", "--quiet"]),
        (lambda p: flexlab.inspect(p), ["inspect"]),
        (lambda p: flexlab.identify([p]), ["identify", "-o", "/dev/null", "--force"]),
    ],
)
def test_errors_carry_the_clis_message(tmp_path, py_call, cli_args):
    bad = tmp_path / "not-a-session.mcap"
    bad.write_bytes(b"this is not an MCAP file")
    r = cli(*cli_args[:1], bad, *cli_args[1:], check=False)
    assert r.returncode != 0
    messages = [line[len("error: "):] for line in r.stderr.splitlines() if line.startswith("error: ")]
    assert messages, r.stderr
    with pytest.raises(flexlab.FlexlabError) as e:
        py_call(bad)
    assert str(e.value) == messages[0]


def test_a_bad_parameter_is_refused_with_a_flexlab_error():
    with pytest.raises(flexlab.FlexlabError, match="observer"):
        flexlab.replay(LAB / "regulate.mcap", params=LAB / "params.toml", observer="no-such-variant")
