#!/usr/bin/env python3
"""Check a flexlab-export `.rrd` with the Rerun Python SDK (rerun-sdk==0.36.3).

    python verify_rrd.py FILE N ROWS [AUX_ROWS]

Checks that the file reads, has one recording, every expected entity (for N chain
masses) with ROWS rows on the `sample` and `time` timelines (AUX_ROWS for the truth
and error series and the references; default ROWS), a contiguous `sample` index 0..ROWS-1 on
/actuator/current, and 0/1 values on /actuator/saturated. Exit status 1 on failure.
"""

import sys
from collections import defaultdict

import pyarrow.compute as pc
from rerun.experimental import RrdReader


def main() -> int:
    path, n, rows = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    aux_rows = int(sys.argv[4]) if len(sys.argv) > 4 else rows
    reader = RrdReader(path)
    recordings = reader.recordings()
    if len(recordings) != 1:
        print(f"{path}: {len(recordings)} recordings, expected 1")
        return 1
    every = [
        "/actuator/current",
        "/actuator/command",
        "/actuator/saturated",
        "/actuator/command_logged",
        "/actuator/saturated_logged",
        "/actuator/position",
        "/actuator/velocity",
        "/observer/disturbance",
        "/observer/reaction_force",
        "/observer/predicted",
    ]
    every += [f"/mass{j}/position/estimate" for j in range(n + 1)]
    every += [f"/mass{j}/velocity/estimate" for j in range(n + 1)]
    aux = [f"/mass{j}/position/{w}" for j in range(1, n + 1) for w in ("truth", "error")]
    # The references are formed where the ground truth is (the replay judges against them).
    aux += [f"/mass{j}/velocity/reference" for j in range(n + 1)]
    aux += ["/observer/reaction_force_reference"]
    expected = {e: rows for e in every}
    expected.update({e: aux_rows for e in aux})

    counts = defaultdict(int)
    timelines = defaultdict(set)
    samples = []
    saturated = set()
    for chunk in reader.stream():
        if chunk.is_static:
            continue
        counts[chunk.entity_path] += chunk.num_rows
        timelines[chunk.entity_path].update(chunk.timeline_names)
        if chunk.entity_path == "/actuator/current":
            batch = chunk.to_record_batch()
            samples.extend(batch.column(batch.schema.get_field_index("sample")).to_pylist())
        if chunk.entity_path == "/actuator/saturated":
            batch = chunk.to_record_batch()
            for i, field in enumerate(batch.schema):
                if field.name.endswith("scalars"):
                    flat = pc.list_flatten(batch.column(i))
                    saturated.update(pc.unique(flat).to_pylist())
    errors = []
    for entity, want in expected.items():
        if counts.get(entity, 0) != want:
            errors.append(f"{entity}: {counts.get(entity, 0)} rows, expected {want}")
        elif not {"sample", "time"} <= timelines[entity]:
            errors.append(f"{entity}: timelines {sorted(timelines[entity])}")
    extra = set(counts) - set(expected)
    if extra:
        errors.append(f"unexpected entities: {sorted(extra)}")
    if sorted(samples) != list(range(rows)):
        errors.append("/actuator/current: sample index is not 0..ROWS-1")
    if not saturated <= {0.0, 1.0}:
        errors.append(f"/actuator/saturated values {sorted(saturated)}")
    for e in errors:
        print(f"{path}: {e}")
    if not errors:
        print(f"{path}: ok ({len(expected)} entities, {rows} samples)")
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main())
