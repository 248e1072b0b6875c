"""The PCTL a DTMC user asks for, parsed and checked on the host (verify.host).

Properties, in Storm's syntax:

    P=? [F "a"]            P=? [F<=10 "a"]        P=? [G "a"]      P=? [G<=10 "a"]
    P=? [!"a" U "b"]       P=? ["a" U<=10 "b"]    R=? [F "a"]

State formulas combine labels with `!`, `&`, `|`, parentheses, `true` and
`false`. `G φ` is 1 − P(F ¬φ). `R=? [F φ]` is the expected state reward
accumulated before φ is reached (+inf where φ is reached with probability < 1),
from the model's state rewards. Anything else (nested P, steady state, other
operators) is refused with one line naming it.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from mjx_standup.verify import host

if TYPE_CHECKING:
    import scipy.sparse as sp


class PropertyError(ValueError):
    """A property that cannot be parsed or checked here (one line)."""


_TOKEN = re.compile(
    r'\s*(?:(P=\?|R=\?)|("[^"]*")|(<=)|(\d+)|(true|false|U|F|G|X)(?![A-Za-z0-9_])'
    r"|([!&|()\[\]])|(\S))"
)


def _tokens(text: str) -> list[str]:
    out = []
    for m in _TOKEN.finditer(text):
        tok = next(g for g in m.groups() if g is not None)
        if m.group(7) is not None:
            raise PropertyError(f"{text!r}: unexpected {tok!r}")
        out.append(tok)
    return out


@dataclass(frozen=True)
class Property:
    text: str
    kind: str  # "P" or "R"
    op: str  # "F", "G" or "U"
    left: object  # state formula (U only), else None
    right: object  # state formula
    steps: int | None  # the bound k of F<=k, G<=k, U<=k


class _Parser:
    def __init__(self, text: str):
        self.text, self.toks, self.i = text, _tokens(text), 0

    def peek(self):
        return self.toks[self.i] if self.i < len(self.toks) else None

    def take(self, want=None):
        tok = self.peek()
        if tok is None or (want is not None and tok != want):
            found = "the end" if tok is None else repr(tok)
            raise PropertyError(
                f"{self.text!r}: expected {want or 'more'}, found {found}"
            )
        self.i += 1
        return tok

    def prop(self) -> Property:
        kind = self.take()
        if kind not in ("P=?", "R=?"):
            raise PropertyError(
                f"{self.text!r}: properties start with P=? or R=? (found {kind!r})"
            )
        self.take("[")
        if self.peek() in ("F", "G"):
            op = self.take()
            steps = self.bound()
            left, right = None, self.state()
        elif self.peek() == "X":
            raise PropertyError(f"{self.text!r}: the next operator X is not supported")
        else:
            left = self.state()
            op = self.take("U")
            steps = self.bound()
            right = self.state()
        self.take("]")
        if self.peek() is not None:
            raise PropertyError(f"{self.text!r}: unexpected {self.peek()!r} at the end")
        if kind == "R=?" and (op != "F" or steps is not None):
            raise PropertyError(f"{self.text!r}: rewards support R=? [F φ] only")
        return Property(self.text, kind[0], op, left, right, steps)

    def bound(self):
        if self.peek() != "<=":
            return None
        self.take("<=")
        tok = self.take()
        if not tok.isdigit():
            raise PropertyError(f"{self.text!r}: a step bound must be a whole number")
        return int(tok)

    def state(self):
        left = self.conj()
        while self.peek() == "|":
            self.take()
            left = ("|", left, self.conj())
        return left

    def conj(self):
        left = self.neg()
        while self.peek() == "&":
            self.take()
            left = ("&", left, self.neg())
        return left

    def neg(self):
        if self.peek() == "!":
            self.take()
            return ("!", self.neg())
        return self.atom()

    def atom(self):
        tok = self.take()
        if tok == "(":
            inner = self.state()
            self.take(")")
            return inner
        if tok in ("true", "false"):
            return (tok,)
        if tok.startswith('"'):
            return ("label", tok[1:-1])
        if tok in ("P=?", "R=?"):
            raise PropertyError(f"{self.text!r}: nested P or R is not supported")
        raise PropertyError(f"{self.text!r}: expected a label, found {tok!r}")


def parse(text: str) -> Property:
    """The property `text` (PropertyError with the reason otherwise)."""
    return _Parser(text).prop()


def states(formula, labels: dict, n: int) -> np.ndarray:
    """The mask of the states satisfying a state formula."""
    head = formula[0]
    if head == "label":
        name = formula[1]
        if name not in labels:
            known = ", ".join(sorted(labels)) or "none"
            raise PropertyError(f"no label {name!r} in the model (labels: {known})")
        out = np.zeros(n, bool)
        out[labels[name]] = True
        return out
    if head == "true":
        return np.ones(n, bool)
    if head == "false":
        return np.zeros(n, bool)
    if head == "!":
        return ~states(formula[1], labels, n)
    a, b = states(formula[1], labels, n), states(formula[2], labels, n)
    return a & b if head == "&" else a | b


def check(
    dtmc,
    prop: Property,
    *,
    inits,
    epsilon: float = host.DEFAULT_EPSILON,
    rewards: np.ndarray | None = None,
    matrix: sp.csr_matrix | None = None,
    live: np.ndarray | None = None,
    graph: host.Graph | None = None,
) -> host.ReachResult:
    """The value of `prop` from every state reachable from `inits`, certified.
    Checking several properties of one model, pass its `matrix` (dtmc.matrix()),
    `graph` (graph.Graph of it) and `live` (host.live_states of them and
    `inits`) to compute them once."""
    m = dtmc.matrix() if matrix is None else matrix
    graph = host.Graph(m) if graph is None else graph
    n = dtmc.n_states
    labels = dtmc.all_labels()
    right = states(prop.right, labels, n)
    if prop.kind == "R":
        if rewards is None:
            raise PropertyError(
                f"{prop.text!r}: the model has no state rewards (DRN rewards, or "
                "--rewards FILE for a .tra model)"
            )
        return host.reward_to_reach(
            m, right, rewards, inits=inits, epsilon=epsilon, live=live, graph=graph
        )
    if prop.op == "G":
        target = ~right
        res = _until(m, target, None, prop.steps, inits, epsilon, live, graph)
        return host.ReachResult(
            values=1.0 - res.values,
            lower=1.0 - res.upper,
            upper=1.0 - res.lower,
            bound=res.bound,
            certified=res.certified,
            iterations=res.iterations,
            method=res.method,
            seconds=res.seconds,
        )
    avoid = None if prop.left is None else ~states(prop.left, labels, n)
    return _until(m, right, avoid, prop.steps, inits, epsilon, live, graph)


def _until(m, target, avoid, steps, inits, epsilon, live, graph):
    if steps is None:
        return host.until(
            m,
            target,
            avoid=avoid,
            inits=inits,
            epsilon=epsilon,
            live=live,
            graph=graph,
        )
    return host.bounded_until(
        m, target, steps, avoid=avoid, inits=inits, live=live, graph=graph
    )
