"""Explicit-format I/O: Storm's own fixtures, round trips, and clear errors."""

import os

import numpy as np
import pytest

from mjx_standup.verify.dtmc import Dtmc
from mjx_standup.verify.explicit import (
    ModelFileError,
    load_dtmc,
    read_drn,
    read_lab,
    read_mdp_tra,
    read_tra,
    write_drn,
    write_lab,
    write_tra,
)
from mjx_standup.verify.reach import reach


def test_die_loads_with_expected_shape(storm_files):
    m = load_dtmc(f"{storm_files}/tra/die.tra", f"{storm_files}/lab/die.lab")
    assert m.n_states == 13 and m.n_transitions == 20 and m.init == 0
    np.testing.assert_allclose(m.row_sums(), 1.0)
    assert m.labels["one"].tolist() == [7]


@pytest.mark.parametrize(
    "name, problem",
    [
        ("wrong_format_header1.tra", "STATSE"),
        ("wrong_format_header2.tra", "bad state id '0.2'"),
        ("wrong_format_transition.tra", "bad state id '0.5'"),
        ("dtmc_deadlock.tra", "expected the header 'dtmc'"),
        ("dtmc_doubledLines.tra", "given twice"),
        ("mdp.tra", "is not a DTMC"),
        ("ctmc.tra", "is not a DTMC"),
    ],
)
def test_storm_malformed_tra_fixtures_are_refused(storm_files, name, problem):
    with pytest.raises(ModelFileError) as e:
        read_tra(f"{storm_files}/tra/{name}")
    assert problem in str(e.value) and name in str(e.value)


@pytest.mark.parametrize(
    "name, problem",
    [
        ("declarationMisspell.lab", "#DECLARATION"),
        ("labelForNonexistentState.lab", "state 354"),
        ("undeclaredLabelsGiven.lab", "'phi' is not declared"),
        ("noEndTag.lab", "#END"),
        ("swappedStateAndProposition.lab", "bad state id 'phi'"),
        ("doubledLines.lab", None),
    ],
)
def test_storm_lab_fixtures(storm_files, name, problem):
    path = f"{storm_files}/lab/{name}"
    if problem is None:  # repeated labels are harmless: Storm accepts them too
        labels = read_lab(path, 6)
        assert labels["two"].tolist() == [1, 2, 5]
        return
    with pytest.raises(ModelFileError) as e:
        read_lab(path, 10)
    assert problem in str(e.value)


def test_general_dtmc_fixture_accepts_mixed_case_header(storm_files):
    n, src, dst, prob = read_tra(f"{storm_files}/tra/dtmc_general.tra")
    assert n == 8 and src.size == 17


def _write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    "body, problem",
    [
        ("dtmc\n0 1 0.5\n0 0 0.49\n1 1 1\n", "row 0 sums to 0.99"),
        ("dtmc\n0 1 -0.5\n0 0 1.5\n1 1 1\n", "not in [0, 1]"),
        ("dtmc\n0 1 nan\n1 1 1\n", "not in [0, 1]"),
        ("dtmc\n0 1 1\n", "deadlock: state 1"),
        ("dtmc\n0 1 1 7\n1 1 1\n", "expected 'source target probability'"),
        ("", "empty file"),
    ],
)
def test_bad_tra_lines_name_the_line(tmp_path, body, problem):
    p = _write(tmp_path, "m.tra", body)
    with pytest.raises(ModelFileError) as e:
        read_tra(p)
    assert problem in str(e.value)
    assert str(e.value).startswith(str(p))


def test_substochastic_row_is_refused_or_normalised(tmp_path):
    # Storm accepts this row and answers 1.0; the true P(F b) of the normalised
    # chain is 0.49 / 0.49 = 1 only after renormalising, so we refuse by default.
    p = _write(tmp_path, "m.tra", "dtmc\n0 0 0.5\n0 1 0.49\n1 1 1\n")
    with pytest.raises(ModelFileError, match="sums to 0.99"):
        read_tra(p)
    with pytest.warns(UserWarning, match="normalised 1 rows"):
        n, src, dst, prob = read_tra(p, normalize=True)
    np.testing.assert_allclose(prob, [0.5 / 0.99, 0.49 / 0.99, 1.0])


def test_missing_init_is_refused(tmp_path):
    tra = _write(tmp_path, "m.tra", "dtmc\n0 0 1\n")
    lab = _write(tmp_path, "m.lab", "#DECLARATION\na\n#END\n0 a\n")
    with pytest.raises(ModelFileError, match="labelled 'init'"):
        load_dtmc(tra, lab)


def test_missing_file_is_a_model_file_error(tmp_path):
    with pytest.raises(ModelFileError, match="no such file"):
        read_tra(tmp_path / "nope.tra")


def _random_dtmc(rng, n):
    src, dst, prob = [], [], []
    for s in range(n):
        d = rng.choice(n, size=min(n, int(rng.integers(1, 4))), replace=False)
        src += [s] * d.size
        dst += d.tolist()
        prob += rng.dirichlet(np.ones(d.size)).tolist()
    return Dtmc.from_coo(n, src, dst, prob, labels={"t": [n - 1]}, init=0)


def _scipy_csr(n, src, dst, prob):
    import scipy.sparse as sp

    m = sp.coo_matrix((prob, (src, dst)), shape=(n, n)).tocsr()
    m.sum_duplicates()
    m.sort_indices()
    return m


@pytest.mark.parametrize("order", ["sorted", "shuffled", "duplicates", "zeros"])
def test_from_coo_equals_scipy_in_every_order(order):
    # Triples already in CSR order skip SciPy's conversion: the same arrays as
    # SciPy's COO -> CSR (duplicates summed, explicit zeros kept) either way.
    rng = np.random.default_rng(11)
    n = 40
    m = _random_dtmc(rng, n)
    src = np.repeat(np.arange(n), np.diff(m.indptr))
    dst, prob = m.indices.astype(np.int64), m.probs.copy()
    if order == "shuffled":
        perm = rng.permutation(src.size)
        src, dst, prob = src[perm], dst[perm], prob[perm]
    elif order == "duplicates":  # one entry split in two halves, adjacent
        src, dst = np.insert(src, 5, src[5]), np.insert(dst, 5, dst[5])
        prob = np.insert(prob, 5, prob[5] / 2)
        prob[6] /= 2
    elif order == "zeros":
        prob[::7] = 0.0
    got = Dtmc.from_coo(n, src, dst, prob)
    want = _scipy_csr(n, src, dst, prob)
    np.testing.assert_array_equal(got.indptr, want.indptr)
    np.testing.assert_array_equal(got.indices, want.indices)
    np.testing.assert_array_equal(got.probs, want.data)
    assert got.indices.dtype == np.int32 and got.indptr.dtype == np.int64


def test_from_coo_refuses_ids_out_of_range():
    with pytest.raises(ValueError):
        Dtmc.from_coo(3, [0, 1], [1, 3], [1.0, 1.0])


def test_tra_lab_and_drn_round_trip(tmp_path):
    m = _random_dtmc(np.random.default_rng(3), 30)
    write_tra(tmp_path / "m.tra", m)
    write_lab(tmp_path / "m.lab", m)
    write_drn(tmp_path / "m.drn", m)
    for back in (
        load_dtmc(tmp_path / "m.tra", tmp_path / "m.lab"),
        read_drn(tmp_path / "m.drn"),
    ):
        np.testing.assert_array_equal(back.indptr, m.indptr)
        np.testing.assert_array_equal(back.indices, m.indices)
        np.testing.assert_array_equal(back.probs, m.probs)
        assert back.labels["t"].tolist() == [29] and back.init == 0


def test_storm_reads_what_we_write(tmp_path):
    stormpy = pytest.importorskip("stormpy")
    m = _random_dtmc(np.random.default_rng(4), 25)
    write_tra(tmp_path / "m.tra", m)
    write_lab(tmp_path / "m.lab", m)
    write_drn(tmp_path / "m.drn", m)
    prop = stormpy.parse_properties('P=? [F "t"]')[0]
    ours = reach(m, m.mask("t"))[0]
    for model in (
        stormpy.build_model_from_explicit(
            str(tmp_path / "m.tra"), str(tmp_path / "m.lab")
        ),
        stormpy.build_model_from_drn(str(tmp_path / "m.drn")),
    ):
        assert model.nr_states == 25 and model.nr_transitions == m.n_transitions
        theirs = stormpy.model_checking(model, prop).get_value(0)
        assert abs(theirs - ours.at(0)) <= ours.bound + 2e-6


def test_storm_mdp_fixture_reads_as_choices(storm_files):
    mdp = read_mdp_tra(os.path.join(storm_files, "tra", "mdp_general.tra"))
    assert mdp.n_states == 6
    sums = np.bincount(mdp.entry_choice, weights=mdp.entry_prob)
    np.testing.assert_allclose(sums, 1.0)


def _both_readers(path, chunk=None):
    """(NumPy byte reader's result or None, the line reader's) for a DRN file;
    `chunk`: the byte reader in pieces of about that many bytes."""
    from mjx_standup.verify import explicit as X

    with open(path, "rb") as f:
        data = f.read()
    lines = data.decode().splitlines()
    n, at = X._drn_header(path, lines)
    end = data.index(b"@model")
    body = data[data.index(b"\n", end) + 1 :]
    fast = (
        X._drn_body_bytes(body, at, n)
        if chunk is None
        else X._drn_body_chunks(body, at, n, chunk)
    )
    return fast, X._drn_body(path, lines, at, n)


@pytest.mark.parametrize("chunk", [None, 7, 300])
def test_drn_byte_reader_equals_the_line_reader(tmp_path, chunk):
    """A written model with labels and a reward, with LF and CRLF line ends, blank
    lines and no final newline: the vectorised reader gives what the line-by-line
    one gives (entries, file line numbers, labels, rewards), read whole or in
    pieces (one state each, or a few)."""
    path = tmp_path / "m.drn"
    rng = np.random.default_rng(3)
    n = 40
    src = np.repeat(np.arange(n), 3)
    dst = rng.integers(0, n, src.size)
    prob = np.tile([0.5, 0.25, 0.25], n)
    d = Dtmc.from_coo(n, src, dst, prob, labels={"goal": np.array([3, 7])}, init=0)
    write_drn(path, d)
    text = path.read_text().replace("state 5\n", "state 5 [2.5] goal\n")
    assert "state 5 [2.5] goal" in text
    (tmp_path / "lf.drn").write_text(text)
    (tmp_path / "crlf.drn").write_bytes(text.replace("\n", "\r\n").encode())
    # No trailing newline, two labels on a state, blank lines between states.
    last = text.rstrip("\n").replace("state 9\n", "state 9 goal init2\n\n")
    (tmp_path / "odd.drn").write_text(last)
    for name in ("lf.drn", "crlf.drn", "odd.drn"):
        fast, slow = _both_readers(tmp_path / name, chunk)
        assert fast is not None, name
        for a, b in zip(fast[:4], slow[:4]):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=name)
        assert fast[4] == slow[4] and fast[5] == slow[5], name
    assert slow[4]["goal"] == {3, 5, 7, 9} and slow[5] == {5: 2.5}


@pytest.mark.parametrize(
    "line, replace",
    [
        ("1 : 0.5", "1 2 : 0.5"),  # three values on a line
        ("1 : 0.5", "1 : 0.5 : 0.1"),  # two colons
        ("state 2", "  // state 2"),  # a comment
        ("state 2", "state x"),  # not an id
        ("state 2", "state 999"),  # beyond @nr_states
        ("1 : 0.5", "1 : 1.5"),  # not a probability
        ("state 2", "state 2 a:b"),  # a colon in a label
    ],
)
def test_drn_byte_reader_declines_what_it_cannot_read(tmp_path, line, replace):
    """Unusual bodies are left to the line reader, which names the line."""
    from mjx_standup.verify import explicit as X

    path = tmp_path / "m.drn"
    d = Dtmc.from_coo(
        3, [0, 0, 1, 2], [1, 2, 2, 2], [0.5, 0.5, 1.0, 1.0], labels={}, init=0
    )
    write_drn(path, d)
    text = path.read_text()
    assert line in text
    path.write_text(text.replace(line, replace, 1))
    data = path.read_bytes()
    lines = data.decode().splitlines()
    n, at = X._drn_header(path, lines)
    body = data[data.index(b"\n", data.index(b"@model")) + 1 :]
    assert X._drn_body_bytes(body, at, n) is None
    assert X._drn_body_chunks(body, at, n, chunk=4) is None  # in pieces too


def test_storm_exported_drn_takes_the_fast_reader(tmp_path):
    """DRN as Storm itself writes it (rewards on state and action lines, tabs),
    from its shipped DTMC examples: the vectorised reader reads each, equal to the
    line reader."""
    import glob

    storm_io = pytest.importorskip("stormpy.io")
    stormpy = pytest.importorskip("stormpy")

    base = os.path.join(os.path.dirname(stormpy.__file__), "examples", "files")
    names = ["brp-16-2.pm", "crowds-5-5.pm", "leader-3-5.pm", "nand-5-2.pm", "die.pm"]
    read = 0
    for f in sorted(glob.glob(os.path.join(base, "dtmc", "*.pm"))):
        if os.path.basename(f) not in names:
            continue
        model = stormpy.build_model(stormpy.parse_prism_program(f))
        path = tmp_path / (os.path.basename(f) + ".drn")
        storm_io.export_to_drn(model, str(path))
        for chunk in (None, 4096):
            fast, slow = _both_readers(path, chunk)
            assert fast is not None, f
            for a, b in zip(fast[:4], slow[:4]):
                np.testing.assert_array_equal(np.asarray(a), np.asarray(b), f)
            assert fast[4] == slow[4] and fast[5] == slow[5], f
        read += 1
    assert read == len(names)


def test_drn_byte_reader_with_random_blanks_equals_the_line_reader(tmp_path):
    """Blanks and tabs of random widths before, after and inside lines (around
    the ':'), and blank lines: each body the vectorised reader accepts gives what
    the line reader gives; most must be accepted."""

    rng = np.random.default_rng(11)
    n = 30
    src = np.repeat(np.arange(n), 2)
    dst = rng.integers(0, n, src.size)
    d = Dtmc.from_coo(
        n, src, dst, np.full(src.size, 0.5), labels={"goal": np.array([4])}, init=0
    )
    write_drn(tmp_path / "m.drn", d)
    text = (tmp_path / "m.drn").read_text().replace("state 6\n", "state 6 [1.5] a\n")
    head, body = text.split("@model\n")
    blanks = ["", " ", "\t", "  \t", "\t\t "]
    accepted = 0
    for k in range(12):
        lines = []
        for ln in body.splitlines():
            w = ln.strip()
            if w[0].isdigit():
                w = w.replace(" : ", rng.choice([" : ", "  :  ", " :\t", "\t: "]))
            lines.append(rng.choice(blanks) + w + rng.choice(blanks))
            if rng.random() < 0.05:
                lines.append(rng.choice(blanks))
        path = tmp_path / f"v{k}.drn"
        path.write_text(head + "@model\n" + "\n".join(lines) + "\n")
        fast, slow = _both_readers(path, None)
        if fast is None:
            continue
        accepted += 1
        for a, b in zip(fast[:4], slow[:4]):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        assert fast[4] == slow[4] and fast[5] == slow[5]
    assert accepted >= 8


def _rows(texts, width=24):
    """[n, width] uint8: each text's bytes, padded with blanks."""
    out = np.full((len(texts), width), 32, np.uint8)
    for i, t in enumerate(texts):
        out[i, : len(t)] = np.frombuffer(t, np.uint8)
    return out


def test_repeated_probabilities_are_parsed_once_each_and_equal_parsing_all():
    from mjx_standup.verify import explicit as X

    rng = np.random.default_rng(5)
    pool = [b"0.5", b"0.25", b"0.9800000000000001", b"1e-3", b"0.1", b"1.0"]
    texts = [pool[i] for i in rng.integers(0, len(pool), 500)]
    rows = _rows(texts)
    first, inverse = X._distinct_rows(rows)
    assert first.size == len(pool)
    np.testing.assert_array_equal(rows[first][inverse], rows)
    np.testing.assert_array_equal(X._floats(rows), [float(t) for t in texts])
    # Values that do not repeat take NumPy's parser on every row: same answer.
    many = [repr(float(x)).encode() for x in rng.random(500)]
    assert X._distinct_rows(_rows(many)) is None
    np.testing.assert_array_equal(X._floats(_rows(many)), [float(t) for t in many])
    # One unreadable value among repeated ones: None (the line reader then names it).
    assert X._floats(_rows(texts[:-1] + [b"0.5x"])) is None


def test_rows_that_share_a_hash_are_not_taken_for_one():
    # Two different 16-byte rows built to collide under the row hash: the check
    # row by row refuses them and every value is parsed on its own.
    from mjx_standup.verify import explicit as X

    a = np.frombuffer(b"0.250000", np.uint64)[0]
    b = np.frombuffer(b"0.125000", np.uint64)[0]
    a1 = np.frombuffer(b"00000001", np.uint64)[0]
    p = np.uint64(0x100000001B3)
    with np.errstate(over="ignore"):
        b1 = (a * p) ^ a1 ^ (b * p)  # a * p ^ a1 == b * p ^ b1
    r1 = np.frombuffer(np.array([a, a1]).tobytes(), np.uint8)
    r2 = np.frombuffer(np.array([b, b1]).tobytes(), np.uint8)
    assert not np.array_equal(r1, r2)
    rows = np.stack([r1, r2] * 40)
    assert X._distinct_rows(rows) is None
    same = np.stack([r1] * 80)
    assert X._distinct_rows(same)[0].size == 1


def test_drn_byte_reader_past_its_window_width_equals_the_line_reader(tmp_path):
    """Probabilities, labels and leading blanks longer than the reader's 64-byte
    windows (a long-hand 0.5, a 92-character label, 70 blanks): the same as the
    line reader."""
    n = 100
    rng = np.random.default_rng(0)
    src = np.repeat(np.arange(n), 2)
    label = "a_very_long_label_name_" * 4
    d = Dtmc.from_coo(
        n, src, rng.integers(0, n, src.size), np.full(src.size, 0.5),
        labels={label: np.array([3, 7])}, init=0,
    )  # fmt: skip
    path = tmp_path / "m.drn"
    write_drn(path, d)
    text = path.read_text().replace(": 0.5\n", ": 0.5" + "0" * 70 + "\n", 7)
    path.write_text(text.replace("\t\t", "\t\t" + " " * 70, 5))
    fast, slow = _both_readers(path)
    assert fast is not None
    for a, b in zip(fast[:4], slow[:4]):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert fast[4] == slow[4] and set(fast[4][label]) == {3, 7}
