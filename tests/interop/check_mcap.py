#!/usr/bin/env python3
"""Decode every message of every channel of flexlab MCAP files with the official Python
`mcap` reader and `mcap-protobuf-support` (schemas from the file's embedded
FileDescriptorSet), and print the message count per channel.

usage: check_mcap.py FILE.mcap [--expect-per-sample N] [FILE.mcap ...]

Exits non-zero on any failure: a file that does not read, a message that does not decode,
a message whose `index`/`time_ns` disagree with the MCAP record, a channel whose sequence
numbers are not 0, 1, 2, …, or (with --expect-per-sample N) a per-sample channel whose
sample indices are not exactly 0..N-1.
"""
import argparse
import math
import sys
from collections import defaultdict

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

SPARSE = ("/events",)


def check(path, expect):
    failures = []
    counts = defaultdict(int)
    indices = defaultdict(list)
    last_seq = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        if summary is None:
            failures.append("no summary")
        schemas = {}
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            topic = channel.topic
            counts[topic] += 1
            schemas[topic] = schema.name if schema else None
            if schema is None or schema.encoding != "protobuf":
                failures.append(f"{topic}: schema is not protobuf")
                continue
            if decoded.DESCRIPTOR.full_name != schema.name:
                failures.append(f"{topic}: decoded as {decoded.DESCRIPTOR.full_name}")
            if decoded.index != 0 or message.publish_time != 0:
                if decoded.time_ns != message.publish_time:
                    failures.append(
                        f"{topic}: message {message.sequence}: time_ns {decoded.time_ns}"
                        f" != publish_time {message.publish_time}"
                    )
            prev = last_seq.get(topic, -1)
            if message.sequence != prev + 1:
                failures.append(f"{topic}: sequence {message.sequence} after {prev}")
            last_seq[topic] = message.sequence
            indices[topic].append(decoded.index)
            # Touch every field so that a bad wire encoding surfaces here.
            for field, value in decoded.ListFields():
                if isinstance(value, float):
                    math.isnan(value)
        if summary is not None and summary.statistics is not None:
            stats = summary.statistics
            total = sum(counts.values())
            if stats.message_count != total:
                failures.append(f"statistics say {stats.message_count} messages, read {total}")
        for channel in (summary.channels.values() if summary else []):
            counts.setdefault(channel.topic, 0)
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    for name in ("flexlab.recorder",):
        if name not in metadata:
            failures.append(f"metadata {name} missing")
    if expect is not None:
        for topic, idx in indices.items():
            if topic.endswith(SPARSE):
                continue
            if idx != list(range(expect)):
                failures.append(f"{topic}: sample indices are not 0..{expect - 1}")
    print(f"{path}:")
    for topic in sorted(counts):
        print(f"  {topic:<42} {counts[topic]:>8} messages  {schemas.get(topic) or ''}")
    print(f"  metadata: {', '.join(sorted(metadata))}")
    return failures


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="+")
    ap.add_argument("--expect-per-sample", type=int, default=None)
    args = ap.parse_args()
    bad = 0
    for path in args.files:
        try:
            failures = check(path, args.expect_per_sample)
        except Exception as e:  # any reader/decoder failure is a failed check
            failures = [f"{type(e).__name__}: {e}"]
        for f in failures:
            print(f"FAIL {path}: {f}", file=sys.stderr)
        bad += bool(failures)
    if bad:
        print(f"{bad} file(s) failed", file=sys.stderr)
        sys.exit(1)
    print("interop: ok")


if __name__ == "__main__":
    main()
