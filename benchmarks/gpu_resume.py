"""What a GPU call can go on from on another machine, in one small tar.

A device call returns at most 16 MiB a file, so `benchmarks/gpu_paper.sh` could
bring back a pipe's states but not a learning run's checkpoint (Q alone is 31,083 ×
730 float32, 90 MB) nor a sweep's: a machine lost between calls meant learning
again. Q is mostly its initial value, so the checkpoints compress to a few MB.

`pack RUNS TAR` writes, for every run directory under RUNS (`runs/gpu`), the files
a resumed call reads, in this order until the tar would pass `--limit` bytes: the
pipe (`states.npz` or the parts of a cut pipe, `config.json`), then learning
(`checkpoint.npz` re-saved compressed, `metrics.jsonl`), then a sweep's monitor
directory (its `checkpoint.npz` compressed, `config.json`, every scenario's
iterations). Whatever did not fit, or was not reached within `--seconds`, is
listed on stderr.

`unpack TAR RUNS` puts them back, never over a file that is already there (a warm
machine keeps its own, newer state), and rewrites a learning run's `q.npy` and
`counts.npz` from its checkpoint when they are missing, as learning itself writes
them at every checkpoint (a sweep reads those two).

    python -m benchmarks.gpu_resume pack runs/gpu "$OUT/resume.tar"
    python -m benchmarks.gpu_resume unpack runs/resume.tar runs/gpu
    python -m benchmarks.gpu_resume unpack runs/resume.tar runs/gpu --pipe-only
"""

from __future__ import annotations

import argparse
import glob
import io
import os
import sys
import tarfile
import time

import numpy as np

LIMIT = 15 * 2**20  # bytes: under the 16 MiB a returned file may have

PIPE = ("states.npz", "pipe_parts.npz", "config.json")
LEARN = ("checkpoint.npz", "metrics.jsonl")


def _compressed(path: str) -> bytes:
    """An .npz re-saved compressed (read without unpickling)."""
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: np.asarray(z[k]) for k in z.files}
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return buf.getvalue()


def _groups(runs: str) -> list[list[tuple[str, str]]]:
    """Groups of (path, name in the tar), most needed first; a group is packed
    whole or not at all (a run's metrics without its checkpoint would read as
    learning done)."""
    dirs = sorted(
        d
        for d in glob.glob(os.path.join(runs, "*"))
        if os.path.isdir(d) and os.path.basename(d) != "jax_cache"
    )

    def group(base: str, names) -> list[tuple[str, str]]:
        return [(os.path.join(base, n), os.path.relpath(os.path.join(base, n), runs))
                for n in names if os.path.isfile(os.path.join(base, n))]  # fmt: skip

    out = [group(d, PIPE) for d in dirs]
    out += [group(d, LEARN) for d in dirs
            if os.path.isfile(os.path.join(d, "checkpoint.npz"))]  # fmt: skip
    for mon in sorted(glob.glob(os.path.join(runs, "*", "monitor"))):
        if os.path.isfile(os.path.join(mon, "checkpoint.npz")):
            out.append(group(mon, ["checkpoint.npz", "config.json"] + sorted(
                os.path.relpath(p, mon)
                for p in glob.glob(os.path.join(mon, "*", "iterations.*"))
            )))  # fmt: skip
    return [g for g in out if g]


def pack(
    runs: str, tar_path: str, limit: int = LIMIT, seconds: float = 30.0
) -> tuple[list[str], list[str]]:
    """(names packed, names left out for the size limit or, once `seconds` have
    passed, for time: a call's end must not run past its limit, and a sweep's
    checkpoint holds a σ table per scenario, about 90 MB each at paper size)."""
    packed, left = [], []
    size = 1024  # the tar's end blocks
    t0 = time.perf_counter()
    with tarfile.open(tar_path, "w") as tar:
        for i, grp in enumerate(_groups(runs)):
            if i and time.perf_counter() - t0 > seconds:  # the first always
                left += [n for _, n in grp]
                continue
            data = [
                _compressed(p) if n.endswith(".npz") else open(p, "rb").read()
                for p, n in grp
            ]
            need = sum(512 + -(-len(x) // 512) * 512 for x in data)
            if size + need > limit:
                left += [n for _, n in grp]
                continue
            for (_, name), x in zip(grp, data):
                info = tarfile.TarInfo(name)
                info.size = len(x)
                tar.addfile(info, io.BytesIO(x))
                packed.append(name)
            size += need
    return packed, left


def _learning_files(run: str) -> bool:
    """q.npy and counts.npz of a learning run from its checkpoint (True if
    written)."""
    ckpt = os.path.join(run, "checkpoint.npz")
    if not os.path.isfile(ckpt) or os.path.exists(os.path.join(run, "q.npy")):
        return False
    from mjx_standup import files
    from mjx_standup.learn import counts as M
    from mjx_standup.learn.run import save_learned

    z = files.load_npz(ckpt)
    save_learned(run, z["q"], M.Counts.from_table_arrays(z))
    return True


def unpack(
    tar_path: str, runs: str, pipe_only: bool = False
) -> tuple[list[str], list[str]]:
    """(names restored, run directories whose q.npy / counts.npz were rewritten).
    `pipe_only`: only each run directory's pipe files, so that learning starts
    anew on the carried pipe (e.g. to time a first batch's compile)."""
    from mjx_standup import files

    restored, rebuilt = [], []
    with tarfile.open(tar_path) as tar:
        for m in tar.getmembers():
            parts = m.name.split("/")
            if not m.isfile() or m.name.startswith("/") or ".." in parts:
                raise SystemExit(f"gpu_resume: error: {tar_path}: bad member {m.name}")
            if pipe_only and (len(parts) != 2 or parts[1] not in PIPE):
                continue
            dst = os.path.join(runs, m.name)
            if os.path.exists(dst):
                continue
            os.makedirs(os.path.dirname(dst), exist_ok=True)
            with tar.extractfile(m) as src:
                files.write_with(dst, lambda f, src=src: f.write(src.read()))
            restored.append(m.name)
    for run in sorted({os.path.join(runs, n.split("/")[0]) for n in restored}):
        if _learning_files(run):
            rebuilt.append(os.path.relpath(run, runs))
    return restored, rebuilt


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("pack")
    p.add_argument("runs")
    p.add_argument("tar")
    p.add_argument("--limit", type=int, default=LIMIT, help="bytes")
    p.add_argument("--seconds", type=float, default=30.0,
                   help="start no group of files after this long")  # fmt: skip
    u = sub.add_parser("unpack")
    u.add_argument("tar")
    u.add_argument("runs")
    u.add_argument("--pipe-only", action="store_true", dest="pipe_only",
                   help="restore only the pipes (states, config)")  # fmt: skip
    args = ap.parse_args(argv)
    if args.cmd == "pack":
        if not os.path.isdir(args.runs):
            print(f"gpu_resume: error: {args.runs} is not a directory", file=sys.stderr)
            return 2
        packed, left = pack(args.runs, args.tar, args.limit, args.seconds)
        print(f"packed {len(packed)} files into {args.tar}", file=sys.stderr)
        if left:
            print(f"left out (over {args.limit} bytes or {args.seconds:g} s): "
                  f"{', '.join(left)}", file=sys.stderr)  # fmt: skip
        return 0
    if not os.path.isfile(args.tar) or not tarfile.is_tarfile(args.tar):
        print(f"gpu_resume: error: {args.tar} is not a tar file", file=sys.stderr)
        return 2
    restored, rebuilt = unpack(args.tar, args.runs, args.pipe_only)
    print(f"restored {len(restored)} files into {args.runs}"
          + (f"; q.npy and counts.npz rebuilt in {', '.join(rebuilt)}" if rebuilt
             else ""), file=sys.stderr)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
