"""Storm/PRISM explicit files: `.tra` (dtmc or mdp), `.lab`, and DRN.

Owns parsing with strict validation (one `ModelFileError` naming file, line and
problem) and writing in the formats Storm reads. Storm itself accepts rows that do
not sum to one and can then answer wrongly; here such rows are refused unless the
caller asks to normalise them.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mjx_standup.files import write_text
from mjx_standup.verify.dtmc import Dtmc

ROW_TOLERANCE = 1e-6  # |Σ_s' P(s, s') − 1| allowed before a row is refused
_LABEL_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


class ModelFileError(ValueError):
    """A model file is malformed; the message names the file and line."""

    def __init__(self, path: str | os.PathLike, line: int | None, problem: str):
        where = f"{path}:{line}" if line is not None else f"{path}"
        super().__init__(f"{where}: {problem}")
        self.path, self.line, self.problem = str(path), line, problem


@dataclass(frozen=True)
class ExplicitMdp:
    """An MDP in Storm's explicit form, rows grouped by state then choice."""

    n_states: int
    choice_state: np.ndarray  # [C] int32, non-decreasing
    choice_local: np.ndarray  # [C] int32, the choice index within its state
    entry_choice: np.ndarray  # [E] int32
    entry_next: np.ndarray  # [E] int32
    entry_prob: np.ndarray  # [E] float64
    labels: dict[str, np.ndarray]  # name -> sorted int64 state ids


def _read_bytes(path: str | os.PathLike) -> bytes:
    try:
        return Path(path).read_bytes()
    except FileNotFoundError:
        raise ModelFileError(path, None, "no such file") from None
    except OSError as e:
        raise ModelFileError(path, None, e.strerror or str(e)) from None


def _decode_lines(path, data: bytes) -> list[str]:
    try:
        return data.decode().splitlines()
    except UnicodeDecodeError:
        raise ModelFileError(path, None, "not a text file") from None


def _read_lines(path: str | os.PathLike) -> list[str]:
    return _decode_lines(path, _read_bytes(path))


def _number(path, lineno, text, kind):
    try:
        if kind is int:
            if not (text.isascii() and text.isdigit()):  # no sign, no blanks
                raise ValueError
            return int(text)
        value = float(text)
    except ValueError:
        what = "state id" if kind is int else "probability"
        raise ModelFileError(path, lineno, f"bad {what} {text!r}") from None
    if not math.isfinite(value) or value < 0 or value > 1:
        raise ModelFileError(path, lineno, f"probability {text} is not in [0, 1]")
    return value


def _reward(path, lineno, text) -> float:
    """A state reward: any finite number."""
    try:
        value = float(text)
    except ValueError:
        raise ModelFileError(path, lineno, f"bad reward {text!r}") from None
    if not math.isfinite(value):
        raise ModelFileError(path, lineno, f"reward {text} is not finite")
    return value


def _ids(tokens) -> np.ndarray | None:
    """Whole ids ≥ 0 from decimal strings, vectorised (None if any is not)."""
    a = np.asarray(tokens)
    if a.size and not np.all(np.char.isdigit(a)):
        return None
    return a.astype(np.int64)


def _probs(tokens) -> np.ndarray | None:
    """Probabilities in [0, 1] from strings, vectorised (None if any is not)."""
    try:
        p = np.asarray(tokens).astype(np.float64)
    except ValueError:
        return None
    if not np.all(np.isfinite(p) & (p >= 0) & (p <= 1)):
        return None
    return p


def _triples(texts: list[str]):
    """(a, b, p) arrays of lines 'a b p', vectorised; None when any line is not
    exactly that (the caller then reads line by line for the precise message)."""
    tokens = " ".join(texts).split()
    if len(tokens) != 3 * len(texts):
        return None
    a, b, p = _ids(tokens[0::3]), _ids(tokens[1::3]), _probs(tokens[2::3])
    if a is None or b is None or p is None:
        return None
    if any(len(t.split()) != 3 for t in texts):
        return None
    return a, b, p


class _FirstLine:
    """The line of each row's first entry, looked up only for a message."""

    def __init__(self, rows, where):
        self.rows, self.where = np.asarray(rows), np.asarray(where)

    def get(self, r):
        hit = np.flatnonzero(self.rows == r)
        return int(self.where[hit[0]]) if hit.size else None


def _check_rows(path, rows, probs, row_lines, n_rows, normalize):
    """Refuse (or normalise) rows whose probabilities do not sum to one."""
    sums = np.bincount(rows, weights=probs, minlength=n_rows)
    bad = np.flatnonzero(np.abs(sums - 1.0) > ROW_TOLERANCE)
    if bad.size == 0:
        return probs
    if not normalize:
        r = int(bad[0])
        line = row_lines.get(r)
        raise ModelFileError(
            path,
            line,
            f"row {r} sums to {sums[r]:.9g}, not 1 (tolerance {ROW_TOLERANCE:g}; "
            f"{bad.size} such rows; --normalize rescales them)",
        )
    zero = bad[sums[bad] == 0]
    if zero.size:
        r = int(zero[0])
        raise ModelFileError(path, row_lines.get(r), f"row {r} has no probability")
    warnings.warn(
        f"{path}: normalised {bad.size} rows that did not sum to 1", stacklevel=3
    )
    return probs / sums[rows]


def read_tra(
    path: str | os.PathLike, *, normalize: bool = False
) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """Read a DTMC `.tra`: returns (n_states, src, dst, prob) sorted by (src, dst).

    Accepts the optional `STATES n` / `TRANSITIONS m` header lines. Refuses any other
    model type, duplicate transitions, deadlocks (states with no outgoing row below
    the largest id) and rows that do not sum to one.
    """
    lines = _read_lines(path)
    body = [(i + 1, ln.strip()) for i, ln in enumerate(lines) if ln.strip()]
    if not body:
        raise ModelFileError(path, None, "empty file")
    lineno, head = body[0]
    if head.lower() != "dtmc":
        if head.lower() in ("mdp", "ctmc", "ma", "ctmdp"):
            raise ModelFileError(
                path, lineno, f"model type {head!r} is not a DTMC (expected 'dtmc')"
            )
        raise ModelFileError(path, lineno, f"expected the header 'dtmc', got {head!r}")
    body = body[1:]
    declared_states = declared_trans = None
    while body and body[0][1].split()[0].upper() in ("STATES", "TRANSITIONS"):
        lineno, text = body.pop(0)
        parts = text.split()
        if len(parts) != 2:
            raise ModelFileError(path, lineno, f"malformed header line {text!r}")
        value = _number(path, lineno, parts[1], int)
        if parts[0].upper() == "STATES":
            declared_states = value
        else:
            declared_trans = value
    fast = _triples([t for _, t in body])
    if fast is not None:
        src_a, dst_a, prob_a = fast
        where_a = np.asarray([ln for ln, _ in body])
    else:  # line by line, for the message that names the bad line
        src, dst, prob, where = [], [], [], []
        for lineno, text in body:
            parts = text.split()
            if len(parts) != 3:
                raise ModelFileError(
                    path, lineno, f"expected 'source target probability', got {text!r}"
                )
            src.append(_number(path, lineno, parts[0], int))
            dst.append(_number(path, lineno, parts[1], int))
            prob.append(_number(path, lineno, parts[2], float))
            where.append(lineno)
        src_a, dst_a = np.asarray(src, np.int64), np.asarray(dst, np.int64)
        prob_a, where_a = np.asarray(prob, np.float64), np.asarray(where)
    if not src_a.size:
        raise ModelFileError(path, None, "no transitions")
    n = int(max(src_a.max(), dst_a.max())) + 1
    if declared_states is not None:
        if n > declared_states:
            i = int(np.argmax(np.maximum(src_a, dst_a) >= declared_states))
            raise ModelFileError(
                path, int(where_a[i]), f"state id beyond the declared {declared_states}"
            )
        n = declared_states
    if declared_trans is not None and declared_trans != src_a.size:
        raise ModelFileError(
            path, None, f"declares {declared_trans} transitions but has {src_a.size}"
        )
    order = np.lexsort((dst_a, src_a))
    src_a, dst_a, prob_a, where_a = (
        src_a[order],
        dst_a[order],
        prob_a[order],
        where_a[order],
    )
    dup = np.flatnonzero((src_a[1:] == src_a[:-1]) & (dst_a[1:] == dst_a[:-1]))
    if dup.size:
        i = int(dup[0]) + 1
        raise ModelFileError(
            path,
            int(where_a[i]),
            f"transition {src_a[i]} -> {dst_a[i]} given twice "
            f"(first on line {where_a[i - 1]})",
        )
    has_row = np.zeros(n, bool)
    has_row[src_a] = True
    if not has_row.all():
        missing = np.flatnonzero(~has_row)
        raise ModelFileError(
            path,
            None,
            f"deadlock: state {missing[0]} has no outgoing transition "
            f"({missing.size} such states)",
        )
    prob_a = _check_rows(path, src_a, prob_a, _FirstLine(src_a, where_a), n, normalize)
    return n, src_a, dst_a, prob_a


def read_lab(path: str | os.PathLike, n_states: int) -> dict[str, np.ndarray]:
    """Read a `.lab` file: `#DECLARATION` names `#END`, then `state label...`."""
    lines = _read_lines(path)
    body = [(i + 1, ln.strip()) for i, ln in enumerate(lines) if ln.strip()]
    if not body or body[0][1] != "#DECLARATION":
        raise ModelFileError(
            path, body[0][0] if body else None, "expected '#DECLARATION' first"
        )
    try:
        end = next(k for k, (_, t) in enumerate(body) if t == "#END")
    except StopIteration:
        raise ModelFileError(
            path, None, "missing '#END' after the declaration"
        ) from None
    declared: list[str] = []
    for lineno, text in body[1:end]:
        for name in text.split():
            if not _LABEL_RE.match(name):
                raise ModelFileError(path, lineno, f"bad label name {name!r}")
            if name in declared:
                raise ModelFileError(path, lineno, f"label {name!r} declared twice")
            declared.append(name)
    members: dict[str, set[int]] = {name: set() for name in declared}
    for lineno, text in body[end + 1 :]:
        parts = text.split()
        state = _number(path, lineno, parts[0], int)
        if state >= n_states:
            raise ModelFileError(
                path, lineno, f"label on state {state}, but the model has {n_states}"
            )
        for name in parts[1:]:
            if name not in members:
                raise ModelFileError(path, lineno, f"label {name!r} is not declared")
            members[name].add(state)
    return {k: np.array(sorted(v), np.int64) for k, v in members.items()}


def load_dtmc(
    tra: str | os.PathLike,
    lab: str | os.PathLike,
    *,
    normalize: bool = False,
) -> Dtmc:
    """Load a `.tra`/`.lab` pair into a `Dtmc`; the initial state is the one
    labelled `init` (at least one; with several, `Dtmc.init` is the first and
    `Dtmc.inits` lists them all)."""
    n, src, dst, prob = read_tra(tra, normalize=normalize)
    labels = read_lab(lab, n)
    init = labels.get("init")
    if init is None or init.size == 0:
        raise ModelFileError(lab, None, "no state is labelled 'init'")
    return Dtmc.from_coo(n, src, dst, prob, labels=labels, init=int(np.min(init)))


def _fmt(p: float) -> str:
    return repr(float(p))


def write_tra(path: str | os.PathLike, dtmc: Dtmc) -> None:
    """Write the transition matrix in Storm's explicit DTMC format."""
    src = np.repeat(np.arange(dtmc.n_states), np.diff(dtmc.indptr))
    rows = [
        f"{s} {d} {_fmt(p)}"
        for s, d, p in zip(src.tolist(), dtmc.indices.tolist(), dtmc.probs.tolist())
    ]
    write_text(path, "dtmc\n" + "\n".join(rows) + "\n")


def write_lab(path: str | os.PathLike, dtmc: Dtmc) -> None:
    """Write the labelling, with `init` first; states without labels are omitted."""
    labels = dtmc.all_labels()
    per_state: dict[int, list[str]] = {}
    for name, states in labels.items():
        for s in states.tolist():
            per_state.setdefault(s, []).append(name)
    lines = ["#DECLARATION", " ".join(labels), "#END"]
    lines += [f"{s} {' '.join(names)}" for s, names in sorted(per_state.items())]
    write_text(path, "\n".join(lines) + "\n")


def write_drn(path: str | os.PathLike, dtmc: Dtmc) -> None:
    """Write Storm's DRN format (what `stormpy.build_model_from_drn` reads)."""
    labels = dtmc.all_labels()
    per_state: dict[int, list[str]] = {}
    for name, states in labels.items():
        for s in states.tolist():
            per_state.setdefault(s, []).append(name)
    out = [
        "// Exported by mjx-standup",
        "@type: DTMC",
        "@value_type: double",
        "@parameters",
        "",
        "@reward_models",
        "",
        "@nr_states",
        str(dtmc.n_states),
        "@nr_choices",
        str(dtmc.n_states),
        "@model",
    ]
    for s in range(dtmc.n_states):
        names = per_state.get(s, [])
        out.append(f"state {s}" + (" " + " ".join(names) if names else ""))
        out.append("\taction 0")
        lo, hi = dtmc.indptr[s], dtmc.indptr[s + 1]
        for d, p in zip(dtmc.indices[lo:hi].tolist(), dtmc.probs[lo:hi].tolist()):
            out.append(f"\t\t{d} : {_fmt(p)}")
    write_text(path, "\n".join(out) + "\n")


def read_drn(path: str | os.PathLike, *, normalize: bool = False) -> Dtmc:
    """Read a DTMC in DRN format (double values; parametric models are refused)."""
    data = _read_bytes(path)
    # The header as text; a body of plain ASCII lines is read by NumPy from the
    # bytes, anything else line by line (every problem named with its line).
    at = data.find(b"@model")
    end = data.find(b"\n", at) if at >= 0 else -1
    parsed = None
    if end >= 0:
        try:
            head = data[: end + 1].decode()
        except UnicodeDecodeError:
            head = None
        if head is not None:
            lines = head.splitlines()
            n_states, model_at = _drn_header(path, lines)
            if model_at == len(lines):
                parsed = _drn_body_chunks(data[end + 1 :], model_at, n_states)
    if parsed is None:
        lines = _decode_lines(path, data)
        n_states, model_at = _drn_header(path, lines)
        parsed = _drn_body(path, lines, model_at, n_states)
    src, dst, prob, where, labels, rewards = parsed
    src_a, dst_a = np.asarray(src, np.int64), np.asarray(dst, np.int64)
    prob_a = np.asarray(prob, np.float64)
    where = np.asarray(where)
    prob_a = _check_rows(
        path, src_a, prob_a, _FirstLine(src_a, where), n_states, normalize
    )
    init = labels.get("init", set())
    if not init:
        raise ModelFileError(path, None, "no state is labelled 'init'")
    lab = {k: np.array(sorted(v), np.int64) for k, v in labels.items()}
    out = Dtmc.from_coo(n_states, src_a, dst_a, prob_a, labels=lab, init=min(init))
    if rewards:
        r = np.zeros(n_states)
        r[list(rewards)] = list(rewards.values())
        out = dataclasses.replace(out, rewards=r)
    return out


def _drn_header(path, lines) -> tuple[int, int]:
    """(@nr_states, index of the first body line) of a DRN file's lines."""
    n_states = None
    model_at = None
    for i, raw in enumerate(lines):
        text = raw.strip()
        if text.startswith("@type:"):
            kind = text.split(":", 1)[1].strip()
            if kind != "DTMC":
                raise ModelFileError(path, i + 1, f"model type {kind!r} is not a DTMC")
        elif text == "@parameters":
            nxt = lines[i + 1].strip() if i + 1 < len(lines) else ""
            if nxt and not nxt.startswith("@"):
                raise ModelFileError(path, i + 2, "parametric models are not supported")
        elif text == "@nr_states" and i + 1 < len(lines):
            n_states = _number(path, i + 2, lines[i + 1].strip(), int)
        elif text == "@model":
            model_at = i + 1
            break
    if n_states is None or model_at is None:
        raise ModelFileError(path, None, "missing '@nr_states' or '@model'")
    return n_states, model_at


def _state_tail(tail: str) -> tuple[str | None, list[str]]:
    """(the first state reward's text or None, the label names) of what follows
    `state N` on its line: `[r] a b`, `[r1, r2] a`, `a b` (ValueError: an unclosed
    '[')."""
    tail = tail.strip()
    reward = None
    if tail.startswith("["):  # state rewards: [r] or [r1, r2, ...]
        close = tail.find("]")
        if close < 0:
            raise ValueError("unclosed state reward '['")
        reward = tail[1:close].split(",")[0].strip()
        tail = tail[close + 1 :]
    return reward, tail.split()


def _drn_body(path, lines, model_at, n_states):
    """The DRN model body read line by line, every problem named with its line:
    (src, dst, prob, line numbers, labels, rewards)."""
    src, dst, prob, where = [], [], [], []
    labels: dict[str, set[int]] = {}
    rewards: dict[int, float] = {}
    state = -1
    for i in range(model_at, len(lines)):
        text = lines[i].strip()
        if not text or text.startswith("//"):
            continue
        parts = text.split()
        if parts[0] == "state":
            state = _number(path, i + 1, parts[1], int)
            if state >= n_states:
                raise ModelFileError(path, i + 1, f"state {state} beyond @nr_states")
            try:
                reward, names = _state_tail(" ".join(parts[2:]))
            except ValueError as e:
                raise ModelFileError(path, i + 1, str(e)) from None
            if reward is not None:
                rewards[state] = _reward(path, i + 1, reward)
            for name in names:
                labels.setdefault(name, set()).add(state)
        elif parts[0] == "action":
            if state < 0:
                raise ModelFileError(path, i + 1, "action before any state")
        elif len(parts) == 3 and parts[1] == ":":
            if state < 0:
                raise ModelFileError(path, i + 1, "transition before any state")
            src.append(state)
            dst.append(_number(path, i + 1, parts[0], int))
            prob.append(_number(path, i + 1, parts[2], float))
            where.append(i + 1)
        else:
            raise ModelFileError(path, i + 1, f"cannot read {text!r}")
    return src, dst, prob, where, labels, rewards


def _blank(x: np.ndarray) -> np.ndarray:
    return (x == 32) | (x == 9) | (x == 10) | (x == 13)


def _digit(x: np.ndarray) -> np.ndarray:
    return (x - np.uint8(48)) < 10  # uint8 wraps below '0'


def _windows(b: np.ndarray, lo: np.ndarray, width: int) -> np.ndarray:
    """[n, width] the bytes b[lo : lo + width] of each position, in one gather
    (blanks past the end)."""
    if lo.size and int(lo.max()) + width > b.size:
        b = np.concatenate([b, np.full(width, 32, np.uint8)])
    rows = np.lib.stride_tricks.as_strided(
        b, shape=(b.size - width + 1, width), strides=(1, 1), writeable=False
    )
    return rows[lo]


_PAD = 64  # blanks after a body's bytes: windows up to this wide need no copy


def _window_reader(b: np.ndarray):
    """win(lo, width): `_windows(b, lo, width)` for an array b that ends with _PAD
    blanks, from one strided view built here (each call is then one gather; a
    view per call cost more than the gather on a small file)."""
    rows = np.lib.stride_tricks.as_strided(
        b, shape=(b.size - _PAD + 1, _PAD), strides=(1, 1), writeable=False
    )

    def win(lo: np.ndarray, width: int) -> np.ndarray:
        return rows[lo, :width] if width <= _PAD else _windows(b, lo, width)

    return win


def _leading(mask: np.ndarray) -> np.ndarray:
    """How many leading entries of each row of a [n, w] bool array are True."""
    padded = np.zeros((mask.shape[0], mask.shape[1] + 1), bool)
    padded[:, :-1] = mask
    return padded.argmin(axis=1)


def _lead2() -> np.ndarray:
    """[65536] how many of a uint16's two bytes (first = low, little-endian) are
    leading blanks."""
    lo, hi = np.divmod(np.arange(65536), 256)[::-1]
    a, b = _blank(lo), _blank(hi)
    return a.astype(np.int64) + (a & b)


_LEAD2 = _lead2()


def _skip(win, pos: np.ndarray, stop: np.ndarray) -> np.ndarray:
    """pos moved forward (in place) past blanks, never past stop (two bytes a
    step, looked up in a table; win a `_window_reader`)."""
    idx = np.arange(pos.size)
    while idx.size:
        at = pos[idx]
        pair = np.ascontiguousarray(win(at, 2)).view("<u2").ravel()
        n = np.minimum(_LEAD2[pair], stop[idx] - at)
        pos[idx] = at + n
        idx = idx[n == 2]
    return pos


def _integers(win: np.ndarray, n: np.ndarray) -> np.ndarray | None:
    """The decimal integers written by the first n bytes of each window row, all
    digits (None: one is empty or longer than 18 digits)."""
    if n.size == 0:
        return np.zeros(0, np.int64)
    if n.min() < 1 or n.max() > min(18, win.shape[1]):
        return None
    val = np.zeros(n.size, np.int64)
    for k in range(int(n.max())):
        val = np.where(k < n, val * 10 + (win[:, k] - 48), val)
    return val


DRN_CHUNK = 1 << 21  # bytes of DRN body per piece that `_drn_body_chunks` reads


def _drn_body_chunks(body: bytes, model_at: int, n_states: int, chunk=None):
    """`_drn_body_bytes` of the body cut into pieces of about `chunk` bytes at
    state lines, read on threads (NumPy lets go of the GIL in its loops) and
    joined: the same result, or None where any piece is unusual. Pieces that fit
    in the caches are read faster than one big body even on one core (22.5 MB:
    0.46–0.54 s in 2 MB pieces one after the other against 0.80 s whole, 0.33 s
    on two threads)."""
    chunk = chunk or DRN_CHUNK
    cuts = [0]
    while len(body) - cuts[-1] > 2 * chunk:
        at = body.find(b"\nstate ", cuts[-1] + chunk)
        if at < 0:
            break
        cuts.append(at + 1)
    if len(cuts) == 1:
        return _drn_body_bytes(body, model_at, n_states)
    cuts.append(len(body))
    pieces, line = [], model_at
    for a, b in zip(cuts[:-1], cuts[1:]):
        pieces.append((body[a:b], line))
        line += body.count(b"\n", a, b)
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(min(len(pieces), os.cpu_count() or 1)) as pool:
        parts = list(pool.map(lambda p: _drn_body_bytes(p[0], p[1], n_states), pieces))
    if any(p is None for p in parts):
        return None
    labels: dict[str, set[int]] = {}
    rewards: dict[int, float] = {}
    for part in parts:
        for name, members in part[4].items():
            labels.setdefault(name, set()).update(members)
        rewards.update(part[5])
    joined = (np.concatenate([np.asarray(p[k]) for p in parts]) for k in range(4))
    return (*joined, labels, rewards)


def _drn_body_bytes(body: bytes, model_at: int, n_states: int):
    """The DRN model body read by NumPy from its bytes: (src, dst, prob, line
    numbers, labels, rewards), or None for anything unusual (comments, non-ASCII
    bytes, a line that is not `state N ...`, `action ...` or `N : p`, a number
    written with more than 18 digits, a transition's ':' more than two blanks
    from its target; then the file is read line by line for the precise
    message).

    Work is one pass over the bytes to find the lines, a few over the lines (each
    a gather of a short window of bytes), and NumPy's C parser on the
    probabilities; only states with labels or rewards are looked at in Python,
    once per distinct line tail."""
    if not body or not body.isascii() or b"//" in body or b"\0" in body:
        return None
    # A final newline as a sentinel, then blanks that windows may read past it.
    b = np.frombuffer(body + b"\n" + b" " * _PAD, np.uint8)
    win_at = _window_reader(b)
    nl = np.flatnonzero(b == 10)
    starts = np.concatenate([[0], nl[:-1] + 1])
    # The first non-blank of each line: the leading blanks of an 8-byte window,
    # and a search further only from lines that start with 8 or more.
    lead = _leading(_blank(win_at(starts, 8)))
    first = starts + np.minimum(lead, nl - starts)
    more = np.flatnonzero(lead == 8)
    if more.size:
        first[more] = _skip(win_at, first[more], nl[more])
    last = nl.copy()  # one past the last non-blank
    while True:
        back = (last > first) & _blank(b[last - 1])
        if not back.any():
            break
        last -= back
    head = np.where(last > first, b[first], 0)

    def word(w: bytes) -> np.ndarray:  # the lines whose first token is w
        at = np.flatnonzero(head == w[0])
        win = win_at(first[at], len(w) + 1)
        ok = np.all(win[:, :-1] == np.frombuffer(w, np.uint8), axis=1)
        return at[ok & _blank(win[:, -1])]

    state_at, action_at = word(b"state"), word(b"action")
    ti = np.flatnonzero(_digit(head))  # transition lines `N : p`
    if (
        state_at.size == 0
        or state_at.size + action_at.size + ti.size != np.count_nonzero(head)
    ):
        return None  # a line that is none of the three
    if np.count_nonzero(head[: state_at[0]]):
        return None  # something before the first state
    # `N : p`: digits, blanks, the line's one ':' (and the file's ':' are only
    # these), blanks, one value.
    t0, t1 = first[ti], last[ti]
    id_width = len(str(max(n_states - 1, 0)))  # the widest state id
    win = win_at(t0, id_width + 4)
    n_d = _leading(_digit(win))
    colon = _leading(win != 58)
    k = np.arange(win.shape[1])
    gap = (k >= n_d[:, None]) & (k < colon[:, None])
    if not (
        np.all(colon < win.shape[1])
        and np.all(colon > n_d)
        and np.all(t0 + colon < t1 - 1)
        and np.all(_blank(win) | ~gap)
        and body.count(b":") == ti.size
    ):
        return None
    dst = _integers(win, n_d)
    if dst is None:
        return None
    colon = t0 + colon
    p0 = _skip(win_at, colon + 1, t1)
    if not np.all((p0 > colon + 1) & (p0 < t1)):
        return None
    # The probabilities, one row of bytes each padded with blanks, read by NumPy.
    n_p = t1 - p0
    win = win_at(p0, int(n_p.max()) + 1)
    inside = np.arange(win.shape[1]) < n_p[:, None]
    if np.any((win <= 32) & inside):
        return None  # a blank inside a probability: more than one value
    prob = _floats(np.where(inside, win, np.uint8(32)))
    if prob is None or prob.size != ti.size:
        return None
    if not np.all(np.isfinite(prob) & (prob >= 0) & (prob <= 1)):
        return None
    # `state N [tail]`: ids by NumPy; tails (labels, rewards) once per distinct.
    s_end = last[state_at]
    s0 = _skip(win_at, first[state_at] + 5, s_end)
    win = win_at(s0, id_width + 1)
    n_d = np.minimum(_leading(_digit(win)), s_end - s0)
    ids = _integers(win, n_d)
    if ids is None:
        return None
    s1 = s0 + n_d
    tail_at = _skip(win_at, s1.copy(), s_end)
    if not np.all((s1 == s_end) | (tail_at > s1)) or ids.max() >= n_states:
        return None
    labels: dict[str, set[int]] = {}
    rewards: dict[int, float] = {}
    tailed = np.flatnonzero(tail_at < s_end)
    if tailed.size:
        lo, hi = tail_at[tailed], s_end[tailed]
        uniq, inverse = np.unique(_tails(win_at, lo, hi), return_inverse=True)
        order = np.argsort(inverse, kind="stable")
        groups = np.split(ids[tailed][order], np.cumsum(np.bincount(inverse))[:-1])
        for text, members in zip(uniq, groups):
            try:
                reward, names = _state_tail(text.decode())
                r = None if reward is None else float(reward)
            except ValueError:
                return None
            if r is not None and not math.isfinite(r):
                return None
            if r is not None:
                rewards.update(dict.fromkeys(members.tolist(), r))
            for name in names:
                labels.setdefault(name, set()).update(members.tolist())
    # Each state owns the transition lines up to the next state line.
    counts = np.diff(np.searchsorted(ti, np.concatenate([state_at, [nl.size]])))
    src = np.repeat(ids, counts)
    where = model_at + 1 + ti  # file line numbers
    return src, dst, prob, where, labels, rewards


def _tails(win_at, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The byte strings b[lo:hi] as one fixed-width bytes array (win_at a
    `_window_reader` of b)."""
    n = hi - lo
    win = win_at(lo, int(n.max()))
    out = np.where(np.arange(win.shape[1]) < n[:, None], win, np.uint8(0))
    return out.view(f"S{win.shape[1]}").ravel()


def _floats(selected: np.ndarray) -> np.ndarray | None:
    """The numbers of a [n, w] uint8 array, one per row padded with blanks (None:
    unreadable), by NumPy's parser: on each distinct row once where the rows
    repeat (a PRISM model's probabilities do: nand-20-3's 2 MB pieces hold
    about 62,000 values of 180 distinct strings, read in 3.3 ms against 18 ms
    for all of them), else on every row."""
    distinct = _distinct_rows(selected)
    if distinct is None:
        return _parse_floats(selected)
    first, inverse = distinct
    values = _parse_floats(selected[first])
    if values is None or values.size != first.size:
        return None
    return values[inverse]


def _distinct_rows(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """(the index of one row per distinct row, each row's distinct number) of a
    [n, w] uint8 array, or None where its rows do not repeat much (of its first
    512, more than 128 distinct) or two distinct rows share a hash. Rows are
    hashed eight bytes at a time and every row is checked equal, byte for
    byte, to the one that stands for it."""
    n, w = rows.shape
    if n < 64:
        return None
    words = np.zeros((n, -(-w // 8) * 8), np.uint8)
    words[:, :w] = rows
    words = words.view(np.uint64)
    h = words[:, 0].copy()
    for j in range(1, words.shape[1]):
        h = (h * np.uint64(0x100000001B3)) ^ words[:, j]
    if np.unique(h[:512]).size > 128:
        return None
    _, first, inverse = np.unique(h, return_index=True, return_inverse=True)
    inverse = inverse.ravel()
    if not np.array_equal(rows, rows[first][inverse]):
        return None  # a collision: two different rows, one hash
    return first, inverse


def _parse_floats(selected: np.ndarray) -> np.ndarray | None:
    """Every row's number, by NumPy's C parser (None: one it cannot read)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a value NumPy cannot read
        try:
            return np.fromstring(selected.tobytes(), sep=" ")
        except (ValueError, DeprecationWarning):
            return None


def read_mdp_tra(path: str | os.PathLike, *, normalize: bool = False) -> ExplicitMdp:
    """Read an MDP `.tra` (`mdp` header; lines `state choice target probability`)."""
    lines = _read_lines(path)
    body = [(i + 1, ln.strip()) for i, ln in enumerate(lines) if ln.strip()]
    if not body or body[0][1].lower() != "mdp":
        got = body[0][1] if body else ""
        raise ModelFileError(
            path,
            body[0][0] if body else None,
            f"expected the header 'mdp', got {got!r}",
        )
    rows = []
    for lineno, text in body[1:]:
        parts = text.split()
        if len(parts) != 4:
            raise ModelFileError(
                path,
                lineno,
                f"expected 'state choice target probability', got {text!r}",
            )
        rows.append(
            (
                _number(path, lineno, parts[0], int),
                _number(path, lineno, parts[1], int),
                _number(path, lineno, parts[2], int),
                _number(path, lineno, parts[3], float),
                lineno,
            )
        )
    if not rows:
        raise ModelFileError(path, None, "no transitions")
    arr = np.array([r[:3] for r in rows], np.int64)
    prob = np.array([r[3] for r in rows], np.float64)
    where = np.array([r[4] for r in rows])
    order = np.lexsort((arr[:, 2], arr[:, 1], arr[:, 0]))
    arr, prob, where = arr[order], prob[order], where[order]
    same = np.all(arr[1:] == arr[:-1], axis=1)
    if same.any():
        i = int(np.flatnonzero(same)[0]) + 1
        raise ModelFileError(path, int(where[i]), "transition given twice")
    key = arr[:, 0] * (arr[:, 1].max() + 1) + arr[:, 1]
    uniq, entry_choice = np.unique(key, return_inverse=True)
    first = np.searchsorted(key, uniq)
    choice_state = arr[first, 0]
    choice_local = arr[first, 1]
    n = int(max(arr[:, 0].max(), arr[:, 2].max())) + 1
    has_row = np.zeros(n, bool)
    has_row[choice_state] = True
    if not has_row.all():
        raise ModelFileError(
            path, None, f"deadlock: state {np.flatnonzero(~has_row)[0]} has no choice"
        )
    first_line = {int(c): int(where[f]) for c, f in enumerate(first)}
    prob = _check_rows(path, entry_choice, prob, first_line, uniq.size, normalize)
    return ExplicitMdp(
        n_states=n,
        choice_state=choice_state.astype(np.int32),
        choice_local=choice_local.astype(np.int32),
        entry_choice=entry_choice.astype(np.int32),
        entry_next=arr[:, 2].astype(np.int32),
        entry_prob=prob,
        labels={},
    )
