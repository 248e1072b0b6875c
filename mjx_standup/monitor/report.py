"""Figures and the summary table of a monitoring run, from its files alone.

Per scenario (the paper's two figures): `outcomes.png`, terminal outcomes per
iteration as stacked bars, and `probabilities.png`, the unsafe probabilities per
iteration (total and total-af, and fallen, collided, far before repair). For the
run: `summary.md`, one line per fault and repair schedule in the paper's form
(first iteration, after monitoring, our verdict next to the paper's), with the
goal rate of the last iteration pooled over seeds and its 95 % Wilson interval,
and `summary.json` with the same numbers.
"""

from __future__ import annotations

import json
import math
import os
import re

import numpy as np

from mjx_standup.files import RunFileError, load_json, write_text
from mjx_standup.monitor import catalogue
from mjx_standup.monitor.config import MonitorError
from mjx_standup.monitor.store import OUTCOMES, read_rows

COLORS = dict(
    goal="#2a9d4b",
    fallen="#d62728",
    collided="#9467bd",
    far="#ff7f0e",
    other="#b0b0b0",
)


_SLUG = re.compile(r"^[A-Za-z0-9_-][A-Za-z0-9._-]*$")
_SCENARIO_KEYS = ("fault", "schedule", "seed", "slug", "spec")


def _scenarios(out: str) -> list[dict]:
    """The scenarios of a monitoring run with their rows, read from its files and
    checked: a scenario directory is a plain name inside `out` (never a path
    elsewhere), every iterations.csv has the columns and numbers it should."""
    path = os.path.join(out, "config.json")
    if not os.path.exists(path):
        raise MonitorError(f"{path} not found: not a monitoring run directory")
    try:
        meta = load_json(path)
    except RunFileError as e:
        raise MonitorError(str(e)) from None
    scs = meta.get("scenarios")
    if not isinstance(scs, list) or not all(
        isinstance(sc, dict) and all(k in sc for k in _SCENARIO_KEYS) for sc in scs
    ):
        raise MonitorError(f"{path}: not a monitoring run's config (no scenarios)")
    result = []
    for sc in scs:
        slug = sc["slug"]
        if not isinstance(slug, str) or not _SLUG.match(slug):
            raise MonitorError(f"{path}: scenario directory {slug!r} is not a name")
        d = os.path.join(out, slug)
        if os.path.islink(d):
            raise MonitorError(f"{d} is a symbolic link; not writing through it")
        csv_path = os.path.join(d, "iterations.csv")
        rows = read_rows(csv_path) if os.path.exists(csv_path) else []
        ends = _last_ends(os.path.join(d, "iterations.jsonl"), len(rows))
        scripted = (meta.get("scripted") or {}).get(sc["spec"])
        result.append(dict(sc, rows=rows, dir=d, ends=ends, scripted=scripted))
    return result


_END_KEYS = ("end", "step", "state", "action", "episodes")


def _last_ends(path: str, rows: int) -> list[dict]:
    """Where the episodes of a scenario's last iteration ended (the `ends` of
    its last iterations.jsonl line, `learn.loop.episode_ends`); [] for a run
    written before they were recorded, or a line that is not such a list."""
    if rows == 0 or not os.path.exists(path):
        return []
    with open(path) as f:
        lines = [ln for ln in f if ln.strip()]
    if len(lines) < rows:
        return []
    try:
        ends = json.loads(lines[rows - 1]).get("ends", [])
    except (ValueError, AttributeError):
        return []
    ok = isinstance(ends, list) and all(
        isinstance(e, dict) and all(k in e for k in _END_KEYS) for e in ends
    )
    return ends if ok else []


def _pooled_ends(scs: list[dict], top: int = 2) -> list[dict]:
    """The last iteration's ends pooled over seeds, most common first."""
    pooled: dict[tuple, int] = {}
    for sc in scs:
        for e in sc.get("ends", []):
            key = (e["end"], int(e["step"]), int(e["state"]), int(e["action"]))
            pooled[key] = pooled.get(key, 0) + int(e["episodes"])
    order = sorted(pooled.items(), key=lambda kv: (-kv[1], kv[0][1], kv[0][2]))
    return [dict(zip(_END_KEYS, (*key, n), strict=True)) for key, n in order[:top]]


def _describe_end(e: dict) -> str:
    """One end in words, e.g. `30 far at step 12 (action 260 in state 4455)`."""
    n, end, step = e["episodes"], e["end"], e["step"]
    where = f"action {e['action']} in state {e['state']}"
    if end == "reset":
        return f"{n} reset at step {step} (state {e['state']}: no action tried there)"
    if end == "cap":
        return f"{n} at the step cap (last: {where})"
    return f"{n} {end} at step {step} ({where})"


def _describe_scripted(ref: dict | None) -> str:
    if not ref:
        return "(not recorded)"
    if ref["outcome"] == "running":
        return f"does not stand ({ref['step']} actions played)"
    return f"{ref['outcome']} at step {ref['step']}"


def plot_scenario(rows: list[dict], title: str, directory: str) -> list[str]:
    """The two figures of one scenario; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    it = np.array([r["iteration"] for r in rows])
    paths = []
    fig, ax = plt.subplots(figsize=(6, 3.2), dpi=100)
    bottom = np.zeros(it.size)
    for name in (*OUTCOMES, "other"):
        if name == "other":
            v = np.array([r["cap"] + r["reset"] for r in rows], float)
            label = "cap / reset"
        else:
            v = np.array([r[name] for r in rows], float)
            label = name
        ax.bar(it, v, bottom=bottom, color=COLORS[name], label=label, width=0.8)
        bottom += v
    path = os.path.join(directory, "outcomes.png")
    paths.append(_finish(fig, ax, it, "episodes", f"{title}: terminal outcomes", path))

    fig, ax = plt.subplots(figsize=(6, 3.2), dpi=100)
    for key, style, label in (
        ("total", "k-o", "total (before repair)"),
        ("total_af", "k--s", "total-af (after repair)"),
        ("p_fallen", None, "fallen"),
        ("p_collided", None, "collided"),
        ("p_far", None, "far"),
    ):
        v = [r[key] for r in rows]
        if style:
            ax.plot(it, v, style, label=label, ms=4)
        else:
            name = key[2:]
            ax.plot(it, v, "-^", color=COLORS[name], label=label, ms=3)
    # Small probabilities (a well-known model) read on a log axis; a saturated
    # model (values near 1) on the linear [0, 1] axis.
    values = np.array(
        [
            r[k]
            for r in rows
            for k in ("total", "total_af", "p_fallen", "p_collided", "p_far")
        ],
        float,
    )
    if values.size and np.nanmax(values) < 0.5 and np.nanmax(values) > 0:
        ax.set_yscale("log")
        ax.set_ylim(max(np.nanmin(values[values > 0]) / 3, 1e-12), 1.0)
    else:
        ax.set_ylim(-0.02, 1.02)
    ylabel = "P(F unsafe) at the initial state"
    path = os.path.join(directory, "probabilities.png")
    paths.append(_finish(fig, ax, it, ylabel, f"{title}: unsafe probabilities", path))
    return paths


def _finish(fig, ax, it, ylabel: str, title: str, path: str) -> str:
    """Axes labels, ticks and legend of a per-iteration figure; saved and closed."""
    import matplotlib.pyplot as plt

    ax.set_xlabel("iteration")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.set_xticks(it)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def wilson(k: float, n: float, z: float = 1.959963984540054) -> tuple[float, float]:
    """The 95 % Wilson score interval of a binomial proportion k / n."""
    if n <= 0:
        return (0.0, 1.0)
    p = k / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, mid - half), min(1.0, mid + half))


def _episodes(r: dict) -> int:
    return int(sum(r[k] for k in OUTCOMES) + r["cap"] + r["reset"])


def _mix(rows: list[dict]) -> str:
    tot = {k: sum(r[k] for r in rows) for k in (*OUTCOMES, "cap", "reset")}
    parts = [f"{tot[k]} {k}" for k in OUTCOMES if tot[k]]
    if tot["cap"] + tot["reset"]:
        parts.append(f"{tot['cap'] + tot['reset']} cap/reset")
    return ", ".join(parts) or "no episodes"


def summarize(out: str) -> list[dict]:
    """One entry per (fault, schedule): pooled over seeds."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for sc in _scenarios(out):
        if sc["rows"]:
            groups.setdefault((sc["fault"], sc["schedule"]), []).append(sc)
    lines = []
    for (fault, schedule), scs in groups.items():
        first = [s["rows"][0] for s in scs]
        last = [s["rows"][-1] for s in scs]
        n_first = sum(_episodes(r) for r in first)
        n_last = sum(_episodes(r) for r in last)
        g_first = sum(r["goal"] for r in first) / max(n_first, 1)
        g_last = sum(r["goal"] for r in last) / max(n_last, 1)
        lo, hi = wilson(sum(r["goal"] for r in last), n_last)
        case = catalogue.CATALOGUE.get(fault)
        lines.append(
            dict(
                fault=fault,
                spec=scs[0]["spec"],
                schedule=schedule,
                seeds=len(scs),
                iterations=[len(s["rows"]) for s in scs],
                first=_mix(first),
                last=_mix(last),
                goal_first=g_first,
                goal_last=g_last,
                goal_last_ci=[lo, hi],
                total_first=float(np.mean([r["total"] for r in first])),
                total_af_last=float(np.mean([r["total_af"] for r in last])),
                verdict=catalogue.verdict(g_first, g_last),
                paper_first=case.paper_first if case else "",
                paper_after=case.paper_after if case else "",
                paper_verdict=case.paper_verdict if case else "",
                scripted=scs[0].get("scripted"),
                ends_last=_pooled_ends(scs),
            )
        )
    return lines


def _agreement(lines: list[dict]) -> str:
    """One sentence: which of the paper's cases got the paper's verdict here."""
    cases = [ln for ln in lines if ln["paper_verdict"]]
    if not cases:
        return "No case of the paper ran, so no verdict compares with the paper's."
    several = len({ln["schedule"] for ln in cases}) > 1

    def name(ln):
        return f"{ln['fault']} [{ln['schedule']}]" if several else ln["fault"]

    same = [ln for ln in cases if ln["verdict"] == ln["paper_verdict"]]
    other = [ln for ln in cases if ln["verdict"] != ln["paper_verdict"]]
    text = f"The paper's verdict holds here in {len(same)} of {len(cases)} cases"
    if same:
        text += " (" + ", ".join(name(ln) for ln in same) + ")"
    if other:
        text += "; it does not in " + ", ".join(
            f"{name(ln)} ({ln['verdict']} here, {ln['paper_verdict']} in the paper)"
            for ln in other
        )
    return text + "."


def write_summary(out: str) -> str:
    lines = summarize(out)
    md = [
        "| case | repair | seeds | first iteration | after monitoring "
        "| goal rate at the end (95 % CI) | total → total-af | verdict "
        "| paper: first | paper: after | paper verdict |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for ln in lines:
        case = (
            ln["fault"]
            if ln["fault"] == ln["spec"]
            else f"{ln['fault']} ({ln['spec']})"
        )
        lo, hi = ln["goal_last_ci"]
        md.append(
            f"| {case} | {ln['schedule']} | {ln['seeds']} | {ln['first']} "
            f"| {ln['last']} | {ln['goal_last']:.2f} [{lo:.2f}, {hi:.2f}] "
            f"| {ln['total_first']:.3g} → {ln['total_af_last']:.3g} "
            f"| **{ln['verdict']}** | {ln['paper_first']} | {ln['paper_after']} "
            f"| {ln['paper_verdict']} |"
        )
    md.append("")
    md.append(_agreement(lines))
    md.append("")
    md.append(
        "First iteration and after monitoring: episode outcomes pooled over the "
        "seeds, of the first and of the last iteration each scenario ran. total: "
        "P(F fallen | collided | far) of the running policy in the first "
        "iteration; total-af: after repair in the last (means over seeds). "
        "Verdicts: unaffected (goal rate ≥ 0.75 from the first iteration), "
        "recovered (reaches ≥ 0.75), partly (some goal), catastrophic (none)."
    )
    md += [
        "",
        "| case | repair | the scripted stand-up under the fault "
        "| where the last iteration's episodes ended |",
        "|---|---|---|---|",
    ]
    for ln in lines:
        ends = "; ".join(_describe_end(e) for e in ln["ends_last"]) or "(not recorded)"
        md.append(
            f"| {ln['fault']} | {ln['schedule']} | "
            f"{_describe_scripted(ln['scripted'])} | {ends} |"
        )
    md.append("")
    md.append(
        "The scripted stand-up under the fault: one robot, no initial noise, "
        "MuJoCo C, the physical reference. Where it stands up but the monitored "
        "episodes end far or reset, the case failed for want of knowledge, not "
        "of physics: the faulty robot's states lie beyond 0.2 of every learned "
        "state (far), or learning tried no action in them (reset, σ's rule for "
        "such states), and repair only moves σ among actions already tried."
    )
    text = "\n".join(md) + "\n"
    for name, data in (
        ("summary.md", text),
        ("summary.json", json.dumps(lines, indent=1)),
    ):
        write_text(os.path.join(out, name), data)
    return text


def plot_run(out: str) -> list[str]:
    """Every scenario's figures and the summary; returns the files written."""
    written = []
    for sc in _scenarios(out):
        if sc["rows"]:
            title = sc["fault"] + (
                "" if sc["schedule"] == "total" else f", {sc['schedule']}"
            )
            written += plot_scenario(
                sc["rows"], f"{title}, seed {sc['seed']}", sc["dir"]
            )
    write_summary(out)
    written += [os.path.join(out, "summary.md"), os.path.join(out, "summary.json")]
    return written
