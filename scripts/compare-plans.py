#!/usr/bin/env python3
"""Compares two runs of `laplass bench dubins --json` or `laplass plan --json` for the same
seeds, field by field, leaving out the timings (which differ from run to run): the check
that a change moved no plan. Usage: compare-plans.py BEFORE.json AFTER.json"""
import json
import sys

TIMING = {"plan_ms", "refine_ms", "timings_ms", "threads", "torch_threads"}


def walk(a, b, path, diffs):
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if k in TIMING:
                continue
            if k not in a or k not in b:
                diffs.append(f"{path}.{k}: only in {'after' if k in b else 'before'}")
                continue
            walk(a[k], b[k], f"{path}.{k}", diffs)
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            diffs.append(f"{path}: {len(a)} entries before, {len(b)} after")
        for i, (x, y) in enumerate(zip(a, b)):
            walk(x, y, f"{path}[{i}]", diffs)
    elif a != b:
        diffs.append(f"{path}: {a!r} before, {b!r} after")


def main():
    before, after = (json.load(open(p)) for p in sys.argv[1:3])
    diffs = []
    walk(before, after, "", diffs)
    for d in diffs[:50]:
        print(d)
    print(f"{len(diffs)} differences outside the timings")
    return 1 if diffs else 0


if __name__ == "__main__":
    sys.exit(main())
