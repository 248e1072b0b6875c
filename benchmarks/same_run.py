"""Whether learning runs of one configuration and seed are the same run, bit for bit.

On a CPU every backend gives one run per seed (tests/test_learn_loop.py). On a GPU
XLA may sum in a different order from one execution to the next (atomic
scatter-adds), and a last-bit difference in an MJX robot's state can grow, over an
action's contacts, into a different mapped state. This compares run directories
(`q.npy`, `counts.npz`, `metrics.jsonl`, as `mjx-standup learn` leaves them) with
the first and prints one JSON line: for each later run against the first,
whether Q and the counts are equal bit for bit, Q's largest difference, and the
first batch whose outcomes or action count differ (null: none).

    python -m benchmarks.same_run runs/gpu/rep_a runs/gpu/rep_b [--out F.json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np


def _metrics(run: str) -> list[dict]:
    with open(os.path.join(run, "metrics.jsonl")) as f:
        return [json.loads(x) for x in f if x.strip()]


def compare(first: str, other: str) -> dict:
    """How `other` differs from `first` (two learning run directories)."""
    q1 = np.load(os.path.join(first, "q.npy"), allow_pickle=False)
    q2 = np.load(os.path.join(other, "q.npy"), allow_pickle=False)
    same_shape = q1.shape == q2.shape
    with np.load(os.path.join(first, "counts.npz"), allow_pickle=False) as c1:
        with np.load(os.path.join(other, "counts.npz"), allow_pickle=False) as c2:
            counts_equal = sorted(c1.files) == sorted(c2.files) and all(
                np.array_equal(c1[k], c2[k]) for k in c1.files
            )
    m1, m2 = _metrics(first), _metrics(other)
    differs = None
    for i, (a, b) in enumerate(zip(m1, m2)):
        if a["outcomes"] != b["outcomes"] or a.get("actions") != b.get("actions"):
            differs = i
            break
    if differs is None and len(m1) != len(m2):
        differs = min(len(m1), len(m2))
    return dict(
        run=other,
        q_equal=bool(same_shape and np.array_equal(q1, q2)),
        q_max_abs_diff=(
            float(np.max(np.abs(q1.astype(np.float64) - q2))) if same_shape else None
        ),
        counts_equal=bool(counts_equal),
        first_batch_that_differs=differs,
        batches=[len(m1), len(m2)],
    )


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", help="learning run directories (≥ 2)")
    p.add_argument("--out", help="also write the JSON here")
    args = p.parse_args(argv)
    if len(args.runs) < 2:
        print("same_run: give at least two run directories", file=sys.stderr)
        return 2
    for run in args.runs:
        for name in ("q.npy", "counts.npz", "metrics.jsonl"):
            if not os.path.isfile(os.path.join(run, name)):
                print(f"same_run: {run}: no {name}", file=sys.stderr)
                return 2
    report = dict(
        first=args.runs[0], others=[compare(args.runs[0], r) for r in args.runs[1:]]
    )
    text = json.dumps(report)  # one line: a call's pairs append to one JSONL
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
