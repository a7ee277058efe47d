"""Compare every number of two behaviour snapshots (scripts/behaviour_snapshot.sh).

    python scripts/compare_metrics.py BEFORE AFTER [--rtol 1e-5] [--atol 1e-6]

Walks both trees for *.json and *.csv files (checkpoints, TensorBoard events and logs are
not read) and compares them value by value: numbers within float32 tolerance
(|a - b| <= atol + rtol |b|, NaN equal to NaN), booleans, null and non-path strings
exactly, JSON structure (keys, list lengths) and CSV columns and row counts exactly.
Wall-clock quantities are excluded (any key or column with a token wall / walltime /
time / sps / elapsed / eta / compile, or ending in per_s), and so are the device,
the platform, and strings that are paths. A file present in only one tree is a
difference.

A run folder's config.json holds its env config flat ({"env": {"xi": ...}}, run folders
written before EnvConfig's sub-configs) or nested by sub-config ({"env": {"action":
{"xi": ...}}}): its "env" entry is compared by leaf field name (the nested form
flattened), so the two forms compare equal when every field's value is; the summary says
how many config.json files were flattened.

Prints each difference as `file: key: before -> after`, then a summary; exit status 0
when nothing differs, 1 otherwise, 2 on bad arguments.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import re
import sys

EXCLUDED_TOKENS = {"wall", "walltime", "time", "sps", "elapsed", "eta", "compile", "device", "platform"}


def excluded(key: str) -> bool:
    """A wall-clock / machine field (by its key path, e.g. 'training/sps', 'train_wall_s')."""
    tokens = [t for t in re.split(r"[/_.\[\]]+", key.lower()) if t]
    return bool(EXCLUDED_TOKENS & set(tokens)) or key.lower().endswith("per_s")


def _is_path(text: str) -> bool:
    return os.sep in text or text.startswith(("~", "."))


def _number(text: str):
    try:
        return float(text)
    except ValueError:
        return None


class Comparison:
    def __init__(self, rtol: float, atol: float):
        self.rtol, self.atol = rtol, atol
        self.diffs: list[str] = []
        self.exact = self.close = self.skipped = self.flattened = 0

    def numbers(self, where: str, a: float, b: float):
        if (math.isnan(a) and math.isnan(b)) or a == b:
            self.exact += 1
        elif math.isfinite(a) and math.isfinite(b) and abs(a - b) <= self.atol + self.rtol * abs(b):
            self.close += 1
        else:
            rel = abs(a - b) / max(abs(b), 1e-300) if math.isfinite(a) and math.isfinite(b) else math.inf
            self.diffs.append(f"{where}: {a!r} -> {b!r} (|diff| {abs(a - b):.3g}, rel {rel:.3g})")

    def values(self, where: str, key: str, a, b):
        if excluded(key):
            self.skipped += 1
            return
        if isinstance(a, dict) and isinstance(b, dict):
            for k in sorted(set(a) | set(b)):
                sub = f"{key}/{k}" if key else str(k)
                if k not in a or k not in b:
                    if not excluded(sub):
                        self.diffs.append(f"{where}: {sub}: only in {'after' if k not in a else 'before'}")
                    continue
                self.values(where, sub, a[k], b[k])
        elif isinstance(a, list) and isinstance(b, list):
            if len(a) != len(b):
                self.diffs.append(f"{where}: {key}: length {len(a)} -> {len(b)}")
                return
            for i, (x, y) in enumerate(zip(a, b, strict=True)):
                self.values(where, f"{key}[{i}]", x, y)
        elif isinstance(a, bool) or isinstance(b, bool) or a is None or b is None:
            if a is b or a == b and type(a) is type(b):
                self.exact += 1
            else:
                self.diffs.append(f"{where}: {key}: {a!r} -> {b!r}")
        elif isinstance(a, (int, float)) and isinstance(b, (int, float)):
            self.numbers(f"{where}: {key}", float(a), float(b))
        elif isinstance(a, str) and isinstance(b, str):
            if _is_path(a) and _is_path(b):
                self.skipped += 1
            elif a == b:
                self.exact += 1
            else:
                self.diffs.append(f"{where}: {key}: {a!r} -> {b!r}")
        else:
            self.diffs.append(f"{where}: {key}: {a!r} -> {b!r} (types differ)")

    def json_file(self, name: str, path_a: str, path_b: str):
        with open(path_a) as f:
            a = json.load(f)
        with open(path_b) as f:
            b = json.load(f)
        if os.path.basename(name) == "config.json":
            a, b = self.flat_env(name, a), self.flat_env(name, b)
        self.values(name, "", a, b)

    def flat_env(self, name: str, config):
        """config.json with its "env" entry by leaf field name (a nested sub-config's
        fields lifted to the top; a field name found twice is a difference)."""
        env = config.get("env") if isinstance(config, dict) else None
        if not isinstance(env, dict) or not any(isinstance(v, dict) for v in env.values()):
            return config
        flat = {}
        for key, value in env.items():
            for k, v in (value.items() if isinstance(value, dict) else [(key, value)]):
                if k in flat:
                    self.diffs.append(f"{name}: env/{k}: found twice when flattening the nested env config")
                flat[k] = v
        self.flattened += 1
        return {**config, "env": flat}

    def csv_file(self, name: str, path_a: str, path_b: str):
        with open(path_a, newline="") as f:
            a = list(csv.DictReader(f))
        with open(path_b, newline="") as f:
            b = list(csv.DictReader(f))
        if len(a) != len(b):
            self.diffs.append(f"{name}: {len(a)} rows -> {len(b)} rows")
        cols_a = set(a[0]) if a else set()
        cols_b = set(b[0]) if b else set()
        for col in sorted(cols_a ^ cols_b):
            if not excluded(col):
                self.diffs.append(f"{name}: column {col!r} only in {'before' if col in cols_a else 'after'}")
        for i, (ra, rb) in enumerate(zip(a, b, strict=False)):  # a row-count change is reported above
            for col in sorted(cols_a & cols_b):
                if excluded(col):
                    self.skipped += 1
                    continue
                x, y = ra[col], rb[col]
                nx, ny = _number(x or ""), _number(y or "")
                where = f"{name}: row {i} {col}"
                if nx is not None and ny is not None:
                    self.numbers(where, nx, ny)
                elif x == y:
                    self.exact += 1
                else:
                    self.diffs.append(f"{where}: {x!r} -> {y!r}")


def _files(root: str) -> set:
    out = set()
    for folder, _, names in os.walk(root):
        for n in names:
            if n.endswith((".json", ".csv")):
                out.add(os.path.relpath(os.path.join(folder, n), root))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("before")
    p.add_argument("after")
    p.add_argument("--rtol", type=float, default=1e-5)
    p.add_argument("--atol", type=float, default=1e-6)
    args = p.parse_args(argv)
    for root in (args.before, args.after):
        if not os.path.isdir(root):
            print(f"error: {root!r} is not a folder", file=sys.stderr)
            return 2
    cmp = Comparison(args.rtol, args.atol)
    before, after = _files(args.before), _files(args.after)
    for name in sorted(before ^ after):
        cmp.diffs.append(f"{name}: only in {'before' if name in before else 'after'}")
    common = sorted(before & after)
    for name in common:
        pa, pb = os.path.join(args.before, name), os.path.join(args.after, name)
        (cmp.json_file if name.endswith(".json") else cmp.csv_file)(name, pa, pb)
    for line in cmp.diffs:
        print(line)
    print(f"{len(common)} files ({', '.join(common)}): {cmp.exact} values identical, {cmp.close} within "
          f"rtol {args.rtol:g} / atol {args.atol:g}, {len(cmp.diffs)} differ; {cmp.skipped} wall-clock / "
          f"machine / path values not compared"
          + (f"; {cmp.flattened} nested config.json env config(s) compared by leaf field name"
             if cmp.flattened else ""))
    return 1 if cmp.diffs else 0


if __name__ == "__main__":
    sys.exit(main())
