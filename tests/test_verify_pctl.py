"""`check` on model files: the host solver and PCTL properties against Storm, on
random chains and the shipped example; several initial states; stiff chains."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from mjx_standup.verify import host, pctl
from mjx_standup.verify.dtmc import Dtmc
from mjx_standup.verify.explicit import write_drn, write_lab, write_tra

stormpy = pytest.importorskip("stormpy")

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _successors(rng, s, n, out, shape):
    """Successors of s: anywhere ("random"); only later states ("acyclic"); within
    s's block of 4 or in later blocks ("rings": small strongly connected parts)."""
    if shape == "random":
        pool = np.arange(n)
    elif shape == "acyclic":
        pool = np.arange(s + 1, n) if s + 1 < n else np.array([s])
    else:
        block = s // 4 * 4
        ring = np.array([block + (s - block + 1) % min(4, n - block)])
        pool = np.concatenate([ring, np.arange(block + 4, n)])
        k = min(rng.integers(0, out) + 1, pool.size)
        return np.concatenate([ring, rng.choice(pool[1:], k - 1, replace=False)])
    k = min(rng.integers(1, out + 1), pool.size)
    return rng.choice(pool, size=k, replace=False)


def random_dtmc(seed, n=60, out=3, inits=(0,), stiff=False, shape="random"):
    """A random DTMC; `shape` as in `_successors`, states then renumbered at
    random (so that no solver may rely on the ids' order)."""
    rng = np.random.default_rng(seed)
    src, dst, prob = [], [], []
    for s in range(n):
        succ = _successors(rng, s, n, out, shape)
        k = succ.size
        p = rng.dirichlet(np.ones(k))
        if stiff and s % 3 == 0:
            p = np.concatenate([[1 - 4e-4], p * 4e-4])
            succ = np.concatenate([[s], succ])
        src += [s] * len(succ)
        dst += succ.tolist()
        prob += p.tolist()
    labels = {
        "a": np.flatnonzero(rng.random(n) < 0.2),
        "b": np.flatnonzero(rng.random(n) < 0.1),
        "init": np.asarray(inits),
    }
    if shape != "random":
        ids = rng.permutation(n)
        src, dst = ids[np.asarray(src)], ids[np.asarray(dst)]
        labels = {k: np.sort(ids[v]) for k, v in labels.items() if k != "init"}
        labels["init"] = np.asarray(inits)
    return Dtmc.from_coo(n, src, dst, prob, labels=labels, init=min(inits))


PROPS = [
    'P=? [F "a"]',
    'P=? [F ("a" | "b")]',
    'P=? [!"a" U "b"]',
    'P=? [F<=7 "b"]',
    'P=? ["a" U<=4 "b"]',
    'P=? [G !"b"]',
    "P=? [F true]",
    "P=? [F false]",
]
# Storm parses no bounded G: ours must equal 1 − P(F<=k ¬φ).
BOUNDED_G = {'P=? [G<=5 !"a"]': 'P=? [F<=5 "a"]'}


def close(ours, theirs, bound):
    """Within our certified bound plus Storm's default precision (relative 1e-6:
    its value iteration is not exact)."""
    return abs(ours - theirs) <= bound + 2e-6 * abs(theirs) + 1e-12


def storm_values(model, text):
    prop = stormpy.parse_properties(text)[0]
    return np.asarray(stormpy.model_checking(model, prop).get_value_vector())


@pytest.mark.parametrize(
    "seed, shape", [(s, "random") for s in range(6)] + [(6, "acyclic"), (7, "rings")]
)
def test_properties_agree_with_storm_at_every_initial_state(seed, shape, tmp_path):
    from mjx_standup.verify.storm import to_storm

    d = random_dtmc(seed, inits=(0, 7, 13), stiff=seed % 2 == 1, shape=shape)
    model = to_storm(d)
    for text in PROPS:
        res = pctl.check(d, pctl.parse(text), inits=d.inits)
        theirs = storm_values(model, text)
        for s in d.inits:
            assert close(res.at(s), theirs[s], res.bound), (text, s)
        assert res.certified, text
    for text, complement in BOUNDED_G.items():
        res = pctl.check(d, pctl.parse(text), inits=d.inits)
        theirs = 1.0 - storm_values(model, complement)
        for s in d.inits:
            assert close(res.at(s), theirs[s], res.bound), (text, s)


def test_expected_reward_agrees_with_storm():
    import dataclasses

    from mjx_standup.verify.storm import to_storm

    d = random_dtmc(3)
    rng = np.random.default_rng(0)
    d = dataclasses.replace(d, rewards=rng.uniform(0, 2, d.n_states))
    res = pctl.check(d, pctl.parse('R=? [F "b"]'), inits=d.inits, rewards=d.rewards)
    theirs = storm_values(to_storm(d), 'R=? [F "b"]')
    for s in d.inits:
        if np.isinf(theirs[s]):
            assert np.isinf(res.at(s))
        else:
            assert close(res.at(s), theirs[s], res.bound)


def test_a_stiff_chain_with_an_absorbing_init_is_exact_and_fast():
    """The case that made the iteration run for minutes: init absorbing (every
    answer 0), the other states with self-loops near 0.9996."""
    n = 1500
    src, dst, prob = [0], [0], [1.0]
    for s in range(1, n):
        src += [s, s]
        dst += [s, (s + 1) % n]
        prob += [0.9996, 0.0004]
    d = Dtmc.from_coo(
        n, src, dst, prob, labels={"far": np.array([n - 1]), "init": np.array([0])}
    )
    res = host.until(d.matrix(), d.mask("far"), inits=d.inits)
    assert res.at(0) == 0.0 and res.bound == 0.0 and res.seconds < 1.0
    # From state 1 (not reachable from init) nothing is claimed.
    assert np.isnan(res.values[1])
    # The stiff part itself, from state 1: certified by the direct solve.
    res = host.until(d.matrix(), d.mask("far"), inits=[1])
    assert res.certified and abs(res.at(1) - 1.0) <= res.bound + 1e-12


def _prob01_reference(dense: np.ndarray, target, stop):
    """(no, yes) by boolean fixed points on the dense matrix, one state at a
    time: states that can reach the target with stop states absorbing, and
    those that can reach a `no` state avoiding the target."""
    n = dense.shape[0]
    edge = (dense > 0) & ~stop[:, None]

    def can_reach(goal):
        reach = goal.copy()
        while True:
            grown = reach | np.array([edge[s, reach].any() for s in range(n)])
            if np.array_equal(grown, reach):
                return reach
            reach = grown

    no = ~can_reach(target)
    return no, ~can_reach(no) | target


@pytest.mark.parametrize("shape", ["acyclic", "rings", "random"])
@pytest.mark.parametrize("until", [False, True])
def test_prob01_equals_a_dense_fixed_point(shape, until):
    """graph.prob01 (one Graph shared by every property, as `check` does) equals
    a dense boolean fixed point, for F target and for (¬avoid) U target; an
    explicit zero in the matrix is not an edge."""
    from mjx_standup.verify.graph import Graph, prob01, reachable_from

    n = 120
    d = random_dtmc(3, n=n, out=3, stiff=False, shape=shape)
    m = d.matrix().tocsr()
    m.data[::9] = 0.0  # explicit zeros: no edges
    g = Graph(m)
    rng = np.random.default_rng(1)
    dense = m.toarray()
    for _ in range(4):
        target = rng.random(n) < 0.05
        avoid = (rng.random(n) < 0.1) if until else None
        stop = target | (avoid if until else False)
        want = _prob01_reference(dense, target, stop)
        for got in (prob01(g, target, avoid=avoid), prob01(m, target, avoid=avoid)):
            np.testing.assert_array_equal(got[0], want[0])
            np.testing.assert_array_equal(got[1], want[1])
    start = np.zeros(n, bool)
    start[0] = True
    reach = start.copy()
    for _ in range(n):
        reach |= (dense[reach] > 0).any(axis=0)
    np.testing.assert_array_equal(reachable_from(g, start), reach)


@pytest.mark.parametrize(
    "shape, how", [("acyclic", "triangular"), ("rings", "block-lu"), ("random", "lu")]
)
def test_direct_solve_follows_the_structure_and_equals_a_general_solve(shape, how):
    """The maybe block solved in topological order of its components (triangular
    when acyclic, block LU when they are small), else by SuperLU's ordering: each
    equals scipy's general sparse solve of the same system."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    from mjx_standup.verify.graph import prob01

    n = 400
    d = random_dtmc(11, n=n, out=4, stiff=True, shape=shape)
    m = d.matrix().tocsr()
    target = np.zeros(n, bool)
    target[np.random.default_rng(0).choice(n, 40, replace=False)] = True
    no, yes = prob01(m, target)
    idx = np.flatnonzero(~no & ~yes)
    a = m[idx][:, idx].tocsr()
    c = np.asarray(m[idx][:, np.flatnonzero(yes)].sum(axis=1)).ravel()
    assert idx.size > 100
    x, v, used = host._direct(a, c)
    system = (sp.identity(idx.size, format="csc") - a.tocsc()).tocsc()
    assert used == how
    np.testing.assert_allclose(x, spla.spsolve(system, c), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(
        v, spla.spsolve(system, np.ones(idx.size)), rtol=1e-9, atol=1e-12
    )


def _large_component_block(seed=5, n=600):
    """A chain of one large strongly connected part (random successors, some
    self-loops near 1) whose states leak a little to an absorbing "a" state and
    to an absorbing dead end, with the maybe block of P(F "a")."""
    from mjx_standup.verify.graph import prob01

    rng = np.random.default_rng(seed)
    src, dst, prob = [], [], []
    for s in range(n):
        succ = rng.choice(n, size=4, replace=False)
        p = rng.dirichlet(np.ones(4)) * 0.98
        if s % 3 == 0:
            p = np.concatenate([[0.9996], p * 4e-4 / 0.98 * 0.98])
            succ = np.concatenate([[s], succ])
        rest = 1.0 - p.sum()
        src += [s] * (succ.size + 2)
        dst += [*succ.tolist(), n, n + 1]
        prob += [*p.tolist(), rest * 0.3, rest * 0.7]
    src += [n, n + 1]
    dst += [n, n + 1]
    prob += [1.0, 1.0]
    labels = {"a": np.array([n]), "init": np.array([0])}
    d = Dtmc.from_coo(n + 2, src, dst, prob, labels=labels, init=0)
    m = d.matrix().tocsr()
    no, yes = prob01(m, d.mask("a"))
    idx = np.flatnonzero(~no & ~yes)
    a = m[idx][:, idx].tocsr()
    c = np.asarray(m[idx][:, np.flatnonzero(yes)].sum(axis=1)).ravel()
    assert np.bincount(host._components(a)[1]).max() > 4 * host._SMALL_COMPONENT
    return d, a, c


def test_a_large_component_is_certified_from_bicgstab_and_agrees_with_storm():
    """Where a component is large, the candidate comes from BiCGSTAB (an LU of
    such a block fills in fast), and the certified answer equals scipy's
    general solve and Storm's."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    from mjx_standup.verify.storm import to_storm

    d, a, c = _large_component_block()
    res = host.until(d.matrix(), d.mask("a"), inits=np.arange(d.n_states))
    assert res.method == "krylov" and res.certified
    exact = spla.spsolve((sp.identity(a.shape[0], format="csc") - a).tocsc(), c)
    x, v = host._krylov(a, c)
    np.testing.assert_allclose(x, exact, rtol=1e-9, atol=1e-12)
    theirs = storm_values(to_storm(d), 'P=? [F "a"]')
    assert all(close(res.at(s), theirs[s], res.bound) for s in range(d.n_states))


def test_a_bicgstab_candidate_that_fails_the_certificate_falls_back_to_the_lu(
    monkeypatch,
):
    d, a, c = _large_component_block()
    good = host.until(d.matrix(), d.mask("a"), inits=np.arange(d.n_states))
    # A candidate far from the solution cannot pass the check: the LU's does.
    monkeypatch.setattr(host, "_krylov", lambda a, c: (np.zeros_like(c), c * 0 + 1))
    res = host.until(d.matrix(), d.mask("a"), inits=np.arange(d.n_states))
    assert res.method == "direct" and res.certified and res.iterations == 0
    np.testing.assert_allclose(
        res.values, good.values, atol=res.bound + good.bound + 1e-15
    )


def test_host_and_jitted_solvers_agree(tmp_path):
    from mjx_standup.verify.reach import reach

    for seed in range(4):
        d = random_dtmc(seed, n=120, stiff=True)
        t = d.mask("a")
        h = host.until(d.matrix(), t, inits=np.arange(d.n_states))
        j = reach(d, t)[0]
        np.testing.assert_allclose(h.values, j.values, atol=h.bound + j.bound + 1e-12)


def check(*args):
    return subprocess.run(
        [sys.executable, "-m", "mjx_standup.cli", "check", *args],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
    )


def test_cli_without_the_robots_labels_reports_every_label_and_no_total(tmp_path):
    d = random_dtmc(1, inits=(0, 5))
    write_drn(tmp_path / "m.drn", d)
    out = check(str(tmp_path / "m.drn"), "--json", "--cross-check", "storm")
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout)
    assert res["total"] is None and set(res["reach"]) == {"a", "b"}
    assert res["inits"] == [0, 5] and all(v["agrees"] for v in res["storm"].values())
    bad = check(str(tmp_path / "m.drn"), "--unsafe", "fallen")
    assert bad.returncode == 2 and "fallen" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1


def test_cli_properties_and_their_errors(tmp_path):
    d = random_dtmc(2)
    write_tra(tmp_path / "m.tra", d)
    write_lab(tmp_path / "m.lab", d)
    (tmp_path / "m.rew").write_text("".join(f"{s} 1.0\n" for s in range(60)))
    files = [str(tmp_path / "m.tra"), str(tmp_path / "m.lab")]
    props = ['P=? [!"a" U "b"]', 'P=? [F<=3 "b"]', 'R=? [F "b"]']
    argv = files + ["--rewards", str(tmp_path / "m.rew"), "--json", "--cross-check",
                    "storm"]  # fmt: skip
    for p in props:
        argv += ["--property", p]
    out = check(*argv)
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout)
    assert set(res["reach"]) == set(props)
    assert all(v["agrees"] for v in res["storm"].values())
    import contextlib
    import io

    from mjx_standup.cli import main

    for bad, words in (
        ('P=? [F "nope"]', "no label 'nope'"),
        ("P=? [F", "expected"),
        ('P=? [X "a"]', "not supported"),
        ('R=? [F "a"]', "no state rewards"),
    ):
        err = io.StringIO()
        with contextlib.redirect_stderr(err):
            status = main(["check", *files, "--property", bad])
        lines = err.getvalue().strip().splitlines()
        assert status == 2 and len(lines) == 1 and words in lines[0], lines


def test_the_fast_drn_reader_falls_back_to_naming_a_bad_line(tmp_path):
    from mjx_standup.verify.explicit import ModelFileError, read_drn

    d = random_dtmc(4)
    write_drn(tmp_path / "m.drn", d)
    again = read_drn(tmp_path / "m.drn")
    np.testing.assert_array_equal(again.indices, d.indices)
    np.testing.assert_allclose(again.probs, d.probs)
    lines = (tmp_path / "m.drn").read_text().splitlines()
    at = next(i for i, ln in enumerate(lines) if ln.strip().startswith("state 3"))
    for bad in (
        "\t\tgarbage",
        "\t\t5 : x",
        "\t\t5 : 1.5",
        "\t\t5",
        "\t\t1 : 0.5 2 : 0.5",
    ):
        broken = lines[: at + 2] + [bad] + lines[at + 2 :]
        (tmp_path / "b.drn").write_text("\n".join(broken) + "\n")
        with pytest.raises(ModelFileError, match=f"b.drn:{at + 3}"):
            read_drn(tmp_path / "b.drn")


def test_the_maybe_block_cut_equals_scipys_fancy_indexing():
    """host._block (A = P[idx][:, idx] and the row sums into a mask, cut from the
    CSR arrays) equals SciPy's fancy indexing on random sparse matrices, empty
    blocks and empty rows included."""
    import scipy.sparse as sp

    rng = np.random.default_rng(5)
    for _ in range(200):
        n = int(rng.integers(1, 40))
        m = sp.random(n, n, density=float(rng.random()), format="csr", rng=rng)
        m.sort_indices()
        idx = np.flatnonzero(rng.random(n) < rng.random())
        into = rng.random(n) < 0.5
        a, c = host._block(m, idx, into)
        np.testing.assert_array_equal(a.toarray(), m[idx][:, idx].toarray())
        assert a.has_sorted_indices
        ref = np.asarray(m[idx][:, np.flatnonzero(into)].sum(axis=1)).ravel()
        np.testing.assert_allclose(c, ref, rtol=1e-13, atol=0)
