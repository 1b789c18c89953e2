#!/usr/bin/env python3
"""Check a documentation file's shown output against what the command printed.

Usage: check_shown.py DOC.md '$ COMMAND' ACTUAL.txt

The shown output is the fenced ```text block of DOC.md whose first line is `$ COMMAND`;
its lines after that one are compared with ACTUAL.txt's, line by line, after both are
normalised: loopback ports (`127.0.0.1:PORT`) and the run's duration (`, 67.3 s.`) vary
from run to run. A shown line `…` stands for any number of printed lines (trimmed). Exits 1
with the first difference.
"""

import re
import sys


def normalise(line: str) -> str:
    line = re.sub(r"127\.0\.0\.1:\d+", "127.0.0.1:PORT", line)
    line = re.sub(r", \d+(\.\d+)? s\.", ", T s.", line)
    return line.rstrip()


def shown_block(doc: str, command: str) -> list[str]:
    blocks = re.findall(r"```text\n(.*?)```", doc, flags=re.S)
    for b in blocks:
        lines = b.splitlines()
        if lines and lines[0].strip() == command:
            return lines[1:]
    sys.exit(f"no ```text block starting with `{command}`")


def matches(shown: list[str], actual: list[str]) -> tuple[bool, str]:
    i = j = 0
    while i < len(shown):
        s = normalise(shown[i])
        if s.strip() == "…":
            # Skip printed lines until the next shown line matches.
            if i + 1 == len(shown):
                return True, ""
            nxt = normalise(shown[i + 1])
            while j < len(actual) and normalise(actual[j]) != nxt:
                j += 1
            i += 1
            continue
        if j >= len(actual):
            return False, f"shown line {i + 2} `{shown[i]}`: the command printed nothing more"
        if normalise(actual[j]) != s:
            return False, (
                f"shown line {i + 2} differs from printed line {j + 1}:\n"
                f"  shown:   {shown[i]}\n  printed: {actual[j]}"
            )
        i += 1
        j += 1
    if j < len(actual):
        return False, f"printed line {j + 1} `{actual[j]}` is not shown (mark trimmed lines with …)"
    return True, ""


def main() -> None:
    if len(sys.argv) != 4:
        sys.exit(__doc__)
    doc_path, command, actual_path = sys.argv[1:]
    with open(doc_path, encoding="utf-8") as f:
        shown = shown_block(f.read(), command)
    with open(actual_path, encoding="utf-8") as f:
        actual = [l for l in f.read().splitlines()]
    ok, why = matches(shown, actual)
    if not ok:
        sys.exit(f"{doc_path}: the output shown for `{command}` is not what it prints: {why}")
    print(f"{doc_path}: the output shown for `{command}` is what it prints ({len(actual)} lines)")


if __name__ == "__main__":
    main()
