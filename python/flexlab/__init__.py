"""flexlab from Python: the figures of the ``flexlab`` command, tables as Arrow.

Every function runs what the matching ``flexlab`` command runs (the same Rust code, in
this process) and returns what its ``--json`` prints, parsed; tables come through the
Arrow C stream interface without a copy (docs/python.md).
"""

from __future__ import annotations

import json
import os
import warnings
from typing import Iterable, Optional, Union

import pyarrow as pa

from . import _native
from ._native import FlexlabError

__all__ = ["FlexlabError", "FlexlabWarning", "read_session", "replay", "identify", "inspect", "UNITS_METADATA"]

#: Key of the schema metadata holding the units: a JSON object from column name to unit.
UNITS_METADATA = b"flexlab.units"


class FlexlabWarning(UserWarning):
    """What the ``flexlab`` command prints as ``warning: …`` (a replay's warnings, issues and
    read error; an identification's skipped files)."""


PathLike = Union[str, "os.PathLike[str]"]


def _table(stream) -> pa.Table:
    # pyarrow takes the stream's buffers as they are (the PyCapsule interface).
    return pa.RecordBatchReader.from_stream(stream).read_all()


def replay(
    path: PathLike,
    params: Optional[PathLike] = None,
    observer: Optional[str] = None,
    convergence: float = 1.0,
):
    """``flexlab replay PATH [--params P] [--observer O] [--convergence C]`` in memory.

    Returns ``(table, metrics)``: the per-sample rows as a ``pyarrow.Table`` (the columns,
    types and units of the Parquet file ``replay --out`` writes; units in
    ``table.schema.metadata[flexlab.UNITS_METADATA]``), and the dict ``flexlab replay
    --json`` prints for this file (``{"file", "sweep", "report"}``). Raises
    :class:`FlexlabError` when nothing could be replayed.
    """
    stream, report = _native.replay(
        os.fspath(path),
        None if params is None else os.fspath(params),
        observer,
        float(convergence),
    )
    metrics = json.loads(report)
    # What `flexlab replay` prints as `warning: …` on stderr.
    r = metrics["report"]
    for text in [*r.get("warnings", []), *r.get("issues", []), *([r["read_error"]] if r.get("read_error") else [])]:
        warnings.warn(str(text), FlexlabWarning, stacklevel=2)
    if stream is None:
        raise FlexlabError(
            f"{os.fspath(path)}: no sample to replay"
            + (
                " (the file is damaged before its first sample)"
                if metrics["report"].get("read_error")
                else " (no actuator current and encoder messages of one sample index)"
            )
        )
    return _table(stream), metrics


def read_session(path: PathLike, **options) -> pa.Table:
    """The per-sample frames of a session as a ``pyarrow.Table``: the rows of
    :func:`replay` (``.to_pandas()``, ``polars.from_arrow(t)``); ``options`` as there."""
    return replay(path, **options)[0]


def identify(
    paths: Iterable[PathLike],
    validate: Iterable[PathLike] = (),
    friction: Optional[str] = None,
    cutoff: Optional[float] = None,
    tune_noise: bool = True,
    out: Optional[PathLike] = None,
) -> dict:
    """``flexlab identify PATHS… [--validate …] [--friction F] [--cutoff HZ]
    [--no-tune-noise]``: the dict ``--json`` prints (every parameter with its σ);
    ``friction`` ``None`` takes the rig file's ``friction``, else ``"auto"``. With
    ``out``, ``params.toml`` is written there (for :func:`replay`'s ``params``)."""
    text, skipped = _native.identify(
        [os.fspath(p) for p in paths],
        [os.fspath(p) for p in validate],
        friction,
        cutoff,
        bool(tune_noise),
        None if out is None else os.fspath(out),
    )
    result = json.loads(text)
    for file, name in skipped:
        warnings.warn(
            f"{file}: experiment `{name}` is not an identification experiment; skipped",
            FlexlabWarning,
            stacklevel=2,
        )
    return result


def inspect(path: PathLike) -> dict:
    """``flexlab inspect --json PATH``: what the session file holds."""
    return json.loads(_native.inspect(os.fspath(path)))
