"""A monitoring run directory: its rows, per-scenario files, checkpoint and config.

On disk (`out`): `config.json` (config, scenarios, source run, versions), per
scenario `<slug>/iterations.csv` and `<slug>/iterations.jsonl` (one `Row` per
iteration, appended as it finishes) and one `checkpoint.npz` for all scenarios
(σ and counts, renamed into place after the rows are written). A resumed run
trims rows past the checkpoint and replays the rest exactly.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import os

import jax
import numpy as np

from mjx_standup import files
from mjx_standup.learn import counts as M
from mjx_standup.monitor.config import MonitorError, Scenario

OUTCOMES = ("goal", "fallen", "collided", "far")


@dataclasses.dataclass
class Row:
    """One iteration of one scenario: observed outcomes and the model's readings.

    `total` = P(F fallen | collided | far) at the initial state before repair,
    `total_af` after; `p_<label>` before and `p_<label>_af` after repair."""

    iteration: int
    goal: int = 0
    fallen: int = 0
    collided: int = 0
    far: int = 0
    total: float = math.nan
    total_af: float = math.nan
    p_goal: float = math.nan
    p_fallen: float = math.nan
    p_collided: float = math.nan
    p_far: float = math.nan
    p_fallen_af: float = math.nan
    p_collided_af: float = math.nan
    p_far_af: float = math.nan
    bound_reached: bool = False
    seconds: float = 0.0
    # Beyond the paper's columns: episodes that hit the step cap, or reached a
    # state with no tried action (σ: reset), and the repaired goal reading.
    cap: int = 0
    reset: int = 0
    p_goal_af: float = math.nan
    repair_sweeps: int = 0

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


COLUMNS = tuple(f.name for f in dataclasses.fields(Row))


class ScenarioFiles:
    """Per-scenario CSV and JSONL files, appended row by row."""

    def __init__(self, out: str, sc: Scenario):
        self.dir = os.path.join(out, sc.slug)
        if os.path.islink(self.dir):
            raise MonitorError(f"{self.dir} is a symbolic link; not writing through it")
        os.makedirs(self.dir, exist_ok=True)
        self.csv = os.path.join(self.dir, "iterations.csv")
        self.jsonl = os.path.join(self.dir, "iterations.jsonl")
        for p in (self.csv, self.jsonl):
            if os.path.islink(p):
                raise MonitorError(f"{p} is a symbolic link; not writing through it")

    def trim(self, rows: int) -> None:
        """Keep the header and the first `rows` complete rows of both files."""
        for path, header in ((self.csv, True), (self.jsonl, False)):
            if not os.path.exists(path):
                continue
            with open(path) as f:
                lines = [ln for ln in f if ln.endswith("\n")]
            files.write_text(path, "".join(lines[: rows + (1 if header else 0)]))

    def clear(self) -> None:
        for p in (self.csv, self.jsonl):
            if os.path.lexists(p):
                os.remove(p)

    def append(self, row: Row, extra: dict) -> None:
        values = row.as_dict()
        new = not os.path.exists(self.csv)
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=COLUMNS, lineterminator="\n")
        if new:
            w.writeheader()
        w.writerow({k: _cell(values[k]) for k in COLUMNS})
        with open(self.csv, "a") as f:
            f.write(buf.getvalue())
        with open(self.jsonl, "a") as f:
            f.write(json.dumps({**values, **extra}) + "\n")


def _cell(v):
    if isinstance(v, bool):
        return int(v)
    if isinstance(v, float):
        return repr(float(v))
    return v


def read_rows(path: str) -> list[dict]:
    """The rows of an iterations.csv, numbers parsed; MonitorError naming the file
    and line for missing columns, cut rows, text or NaN where numbers belong."""
    try:
        with open(path, newline="") as f:
            reader = csv.DictReader(f)
            header = reader.fieldnames or []
            rows = list(reader)
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        raise MonitorError(f"{path}: not a readable CSV file ({e})") from None
    missing = [c for c in COLUMNS if c not in header]
    if missing:
        raise MonitorError(f"{path}: lacks the columns {', '.join(missing)}")

    def number(v, lineno, column):
        try:
            return int(v)
        except (TypeError, ValueError):
            pass
        try:
            x = float(v)
        except (TypeError, ValueError):
            x = math.nan
        if not math.isfinite(x):
            raise MonitorError(
                f"{path}:{lineno}: {column} must be a finite number, got {v!r}"
            )
        return x

    return [{k: number(r.get(k), i + 2, k) for k in header} for i, r in enumerate(rows)]


def versions() -> dict:
    import mujoco

    return dict(jax=jax.__version__, mujoco=mujoco.__version__, numpy=np.__version__)


def config_json(cfg, scenarios, run, specs, top) -> dict:
    return dict(
        monitor=dataclasses.asdict(cfg),
        scenarios=[
            dataclasses.asdict(s) | dict(slug=s.slug, spec=specs[i])
            for i, s in enumerate(scenarios)
        ],
        run=os.path.abspath(run),
        top_actions=top,
    )


SAME_RUN_KEYS = ("monitor", "scenarios", "run")


def check_same_run(path: str, meta: dict, out: str) -> None:
    """Refuse to resume a run directory made with other settings."""
    try:
        saved = files.load_json(path)
    except files.RunFileError as e:
        raise MonitorError(str(e)) from None
    meta = json.loads(json.dumps(meta))  # tuples as JSON reads them back
    if {k: saved.get(k) for k in SAME_RUN_KEYS} != {k: meta[k] for k in SAME_RUN_KEYS}:
        raise MonitorError(
            f"{out} holds a monitoring run with other settings; resume it with "
            "the same options, or choose another --out"
        )


def save_checkpoint(path, iteration, policies, counts, reasons) -> None:
    arrays = dict(iteration=np.int64(iteration), reasons=np.asarray(reasons, np.int64))
    for g, (pol, cnt) in enumerate(zip(policies, counts)):
        st, ac = np.nonzero(pol)
        arrays[f"g{g}_state"] = st.astype(np.int32)
        arrays[f"g{g}_action"] = ac.astype(np.int32)
        arrays[f"g{g}_prob"] = pol[st, ac]
        arrays.update(cnt.table_arrays(f"g{g}_"))
    files.save_npz(path, **arrays)


def load_checkpoint(path, n_scen, shape):
    """(iteration, policies [S, A] per scenario, Counts per scenario, reasons)."""
    z = files.load_npz(path)
    policies, counts = [], []
    try:
        for g in range(n_scen):
            pol = np.zeros(shape)
            pol[z[f"g{g}_state"], z[f"g{g}_action"]] = z[f"g{g}_prob"]
            policies.append(pol)
            counts.append(M.Counts.from_table_arrays(z, f"g{g}_"))
        return int(z["iteration"]), policies, counts, [int(r) for r in z["reasons"]]
    except KeyError as e:
        raise files.RunFileError(path, f"lacks {e.args[0]!r}") from None
    except files.RunFileError:
        raise
    except (ValueError, IndexError, TypeError) as e:
        raise files.RunFileError(path, f"does not hold a checkpoint ({e})") from None
