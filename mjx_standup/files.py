"""Run files on disk: atomic writes and the observation-counts file format.

Every file a run writes goes through `atomic`: the bytes go to a temporary name
beside the target (`.<name>.tmp<pid>`), which is renamed over the target only once
complete, and removed if writing fails, so a crash never leaves a half-written file
or a stray temporary. Nothing here ever unpickles: arrays are read with
`allow_pickle=False`.

The counts format (`counts.npz`, also inside checkpoints under a prefix) holds the
observation table M as plain arrays: `s`, `a`, `s_next`, `n` (one row per observed
(s, a, s') with its count) and `overflow` (observations that did not fit).
"""

from __future__ import annotations

import contextlib
import json
import os
import zipfile
from collections.abc import Callable, Iterator
from typing import IO

import numpy as np


class RunFileError(ValueError):
    """A run file that cannot be used: the message names the file and the problem."""

    def __init__(self, path: str | os.PathLike, problem: str):
        super().__init__(f"{os.fspath(path)}: {problem}")
        self.path, self.problem = os.fspath(path), problem


def check_writable(directory: str | os.PathLike) -> None:
    """Make `directory` (and parents) and prove a file can be written there, before
    long work starts; RunFileError otherwise."""
    directory = os.fspath(directory)
    if os.path.exists(directory) and not os.path.isdir(directory):
        raise RunFileError(directory, "is not a directory")
    try:
        os.makedirs(directory, exist_ok=True)
        probe = os.path.join(directory, f".write-test.tmp{os.getpid()}")
        with open(probe, "wb") as f:
            f.write(b"x")
        os.remove(probe)
    except OSError as e:
        raise RunFileError(directory, f"cannot write here ({e.strerror})") from None


def _tmp_name(path: str) -> str:
    head, name = os.path.split(path)
    return os.path.join(head, f".{name}.tmp{os.getpid()}")


@contextlib.contextmanager
def atomic(path: str | os.PathLike, mode: str = "wb") -> Iterator[IO]:
    """Open a temporary file for writing; on success rename it to `path`."""
    path = os.fspath(path)
    tmp = _tmp_name(path)
    try:
        with open(tmp, mode) as f:
            yield f
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.remove(tmp)
        raise


def write_with(path: str | os.PathLike, write: Callable[[IO], object]) -> None:
    """`write(f)` into a binary file that appears at `path` only when complete."""
    with atomic(path, "wb") as f:
        write(f)


def write_text(path: str | os.PathLike, text: str) -> None:
    """A text file, atomically."""
    with atomic(path, "w") as f:
        f.write(text)


def write_json(path: str | os.PathLike, obj, indent: int | None = 1) -> None:
    """A JSON file, atomically (NaN and inf refused: they are not JSON)."""
    write_text(path, json.dumps(obj, indent=indent, allow_nan=False) + "\n")


def save_npz(path: str | os.PathLike, **arrays) -> None:
    """An uncompressed .npz of plain arrays, atomically."""
    write_with(path, lambda f: np.savez(f, **arrays))


def load_npz(path: str | os.PathLike, required=()) -> dict[str, np.ndarray]:
    """Every array of an .npz, read without unpickling; RunFileError if the file is
    missing, not an .npz, truncated, holds pickled objects or lacks `required`."""
    if not os.path.isfile(path):
        raise RunFileError(path, "not found")
    try:
        with np.load(path, allow_pickle=False) as z:
            if not isinstance(z, np.lib.npyio.NpzFile):
                raise RunFileError(path, "is a .npy array, not an .npz archive")
            out = {k: np.asarray(z[k]) for k in z.files}
    except RunFileError:
        raise
    except (ValueError, OSError, EOFError, zipfile.BadZipFile, KeyError) as e:
        raise RunFileError(path, f"not a readable .npz file ({_why(e)})") from None
    missing = [k for k in required if k not in out]
    if missing:
        raise RunFileError(path, f"lacks {', '.join(missing)}")
    return out


def load_npy(path: str | os.PathLike) -> np.ndarray:
    """One .npy array, read without unpickling (RunFileError as `load_npz`)."""
    if not os.path.isfile(path):
        raise RunFileError(path, "not found")
    try:
        out = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as e:
        raise RunFileError(path, f"not a readable .npy file ({_why(e)})") from None
    if not isinstance(out, np.ndarray):
        raise RunFileError(path, "is an .npz archive, not a .npy array")
    return out


def load_json(path: str | os.PathLike) -> dict:
    """A JSON object (RunFileError if missing, not JSON, or not an object)."""
    try:
        with open(path) as f:
            out = json.load(f)
    except FileNotFoundError:
        raise RunFileError(path, "not found") from None
    except (OSError, ValueError) as e:
        raise RunFileError(path, f"not a readable JSON file ({_why(e)})") from None
    if not isinstance(out, dict):
        raise RunFileError(path, "does not hold a JSON object")
    return out


def _why(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return text[0][:120] if text else e.__class__.__name__


# ------------------------------------------------------------------ counts

COUNT_FIELDS = ("s", "a", "s_next", "n")


def save_counts(path: str | os.PathLike, arrays, overflow: float = 0.0) -> None:
    """counts.npz: (s, a, s_next, n) rows and the overflow, atomically."""
    fields = {k: np.asarray(x) for k, x in zip(COUNT_FIELDS, arrays)}
    save_npz(path, **fields, overflow=np.float64(overflow))


def read_counts(z, n_states: int, n_actions: int, source: str = "counts") -> tuple:
    """(s, a, s_next, n) from a loaded counts file, checked: one row each, whole
    ids in range, counts finite and ≥ 0."""
    missing = [k for k in COUNT_FIELDS if k not in z]
    if missing:
        raise RunFileError(source, f"lacks {', '.join(missing)}")
    s, a, s2, n = (np.asarray(z[k]) for k in COUNT_FIELDS)
    if not (s.ndim == a.ndim == s2.ndim == n.ndim == 1) or not (
        s.size == a.size == s2.size == n.size
    ):
        raise RunFileError(source, "s, a, s_next and n must be 1-D of one length")
    for name, ids, hi in (
        ("s", s, n_states),
        ("a", a, n_actions),
        ("s_next", s2, n_states),
    ):
        bad = ids.dtype.kind not in "iu" or (
            ids.size and not 0 <= ids.min() <= ids.max() < hi
        )
        if bad:
            raise RunFileError(source, f"{name} must be whole ids in 0..{hi - 1}")
    finite = n.dtype.kind in "iuf" and bool(np.all(np.isfinite(n)))
    if not finite or (n.size and n.min() < 0):
        raise RunFileError(source, "counts n must be finite and ≥ 0")
    return s, a, s2, n
