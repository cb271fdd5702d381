"""Composable observable dictionaries for EDMD: functions that lift feature rows to many more.

A dictionary maps rows (N, d) to (N, m). ``a + b`` stacks two dictionaries' features side by
side; :class:`TimeDelay` builds the rows from a window's history in the first place.

Example:
    >>> import numpy as np
    >>> lift = Identity() + Polynomial(degree=2, bias=True)
    >>> lift.fit(np.zeros((4, 2))).transform(np.ones((1, 2))).shape   # x, 1, and degree 2
    (1, 6)
    >>> lift.names(["a", "b"])
    ['a', 'b', '1', 'a*a', 'a*b', 'b*b']
"""

from __future__ import annotations

from itertools import combinations_with_replacement

import numpy as np

from ekm_lite._checks import as_float_array


class Dictionary:
    """Base class: ``fit`` on rows of data, then ``transform`` rows (N, d) -> (N, m)."""

    def fit(self, X: np.ndarray) -> Dictionary:
        """Learn data-dependent parameters (centers, scales); most dictionaries need none."""
        return self

    def transform(self, X: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def names(self, inputs: list[str]) -> list[str]:  # pragma: no cover - abstract
        """Human-readable feature names, given the names of the input columns."""
        raise NotImplementedError

    def __add__(self, other: Dictionary) -> _Concat:
        return _Concat(self, other)


class _Concat(Dictionary):
    """The features of several dictionaries side by side."""

    def __init__(self, *parts: Dictionary):
        self.parts = [q for p in parts for q in (p.parts if isinstance(p, _Concat) else [p])]

    def fit(self, X):
        for p in self.parts:
            p.fit(X)
        return self

    def transform(self, X):
        return np.concatenate([p.transform(X) for p in self.parts], axis=1)

    def names(self, inputs):
        return [n for p in self.parts for n in p.names(inputs)]

    def __repr__(self):
        return " + ".join(map(repr, self.parts))


class Identity(Dictionary):
    """The input features themselves (so the original coordinates can be read back linearly)."""

    def transform(self, X):
        return np.asarray(X, dtype=np.float64)

    def names(self, inputs):
        return list(inputs)

    def __repr__(self):
        return "Identity()"


class Polynomial(Dictionary):
    """All monomials of total degree 2..degree of the inputs, plus optionally the constant 1.

    Degree-1 terms are left to :class:`Identity`, so ``Identity() + Polynomial(3)`` spans every
    polynomial of degree <= 3 (with ``bias=True`` the constant as well).
    """

    def __init__(self, degree: int = 2, bias: bool = False):
        if degree < 2:
            raise ValueError(f"Polynomial degree must be >= 2 (use Identity for 1), got {degree}")
        self.degree, self.bias = degree, bias

    def _terms(self, d: int) -> list[tuple[int, ...]]:
        return [t for k in range(2, self.degree + 1)
                for t in combinations_with_replacement(range(d), k)]

    def transform(self, X):
        X = np.asarray(X, dtype=np.float64)
        cols = [np.prod(X[:, list(t)], axis=1) for t in self._terms(X.shape[1])]
        if self.bias:
            cols.insert(0, np.ones(X.shape[0]))
        return np.stack(cols, 1) if cols else np.empty((X.shape[0], 0))

    def names(self, inputs):
        out = ["1"] if self.bias else []
        return out + ["*".join(inputs[i] for i in t) for t in self._terms(len(inputs))]

    def __repr__(self):
        return f"Polynomial(degree={self.degree}, bias={self.bias})"


class RBF(Dictionary):
    """Radial basis functions around ``n_centers`` centers drawn from the training rows.

    Inputs are standardized with the training mean and standard deviation first; then
    ``gaussian``: exp(-(r / width)^2) or ``thin_plate``: r^2 log r.
    """

    kinds = ("gaussian", "thin_plate")

    def __init__(self, n_centers: int = 50, width: float = 1.0, kind: str = "gaussian",
                 seed: int = 0):
        if kind not in self.kinds:
            raise ValueError(f"unknown RBF kind {kind!r}; choose from {self.kinds}")
        if n_centers < 1 or not width > 0:
            raise ValueError(f"need n_centers >= 1 and width > 0, got {n_centers}, {width}")
        self.n_centers, self.width, self.kind, self.seed = n_centers, width, kind, seed
        self.centers_ = None

    def fit(self, X):
        X = as_float_array("X", X, 2)
        self.mean_, self.scale_ = X.mean(0), X.std(0) + 1e-12
        rng = np.random.default_rng(self.seed)
        pick = rng.choice(X.shape[0], size=min(self.n_centers, X.shape[0]), replace=False)
        self.centers_ = (X[pick] - self.mean_) / self.scale_  # (n_centers, d)
        return self

    def transform(self, X):
        if self.centers_ is None:
            raise ValueError("RBF dictionary must be fit before transform")
        Z = (np.asarray(X, dtype=np.float64) - self.mean_) / self.scale_
        return np.concatenate([self._features(Z[i : i + 20_000])
                               for i in range(0, max(len(Z), 1), 20_000)], 0)

    def _features(self, Z: np.ndarray) -> np.ndarray:
        r = np.linalg.norm(Z[:, None, :] - self.centers_[None], axis=-1)  # (N, n_centers)
        if self.kind == "gaussian":
            return np.exp(-((r / self.width) ** 2))
        return r**2 * np.log(r + 1e-12)

    def names(self, inputs):
        return [f"rbf{i}" for i in range(self.n_centers)]

    def __repr__(self):
        return f"RBF(n_centers={self.n_centers}, width={self.width}, kind={self.kind!r})"


class TimeDelay:
    """Delay embedding of a window's history into one row of features.

    The row for time T is [y_T, y_{T-1}, ..., y_{T-delays}] and, with ``controls=True``, the
    past controls [u_{T-1}, ..., u_{T-delays}] too (for the double well, x_{T-1}, x_T and
    u_{T-1} pin down the velocity exactly; without u_{T-1} only approximately).
    """

    def __init__(self, delays: int = 1, controls: bool = True):
        if delays < 0:
            raise ValueError(f"delays must be >= 0, got {delays}")
        if controls and delays == 0:
            raise ValueError("controls=True needs delays >= 1")
        self.delays, self.controls = delays, controls

    @property
    def history(self) -> int:
        """The T of the predict convention (observations y_0..y_T are needed)."""
        return self.delays

    def embed(self, y_hist: np.ndarray, u_hist: np.ndarray) -> np.ndarray:
        """(B, T+1, n_y), (B, T, n_u) -> (B, m) rows, newest first."""
        rows = [y_hist[:, ::-1].reshape(y_hist.shape[0], -1)]
        if self.controls:
            rows.append(u_hist[:, ::-1].reshape(u_hist.shape[0], -1))
        return np.concatenate(rows, 1)

    def names(self, n_y: int, n_u: int) -> list[str]:
        """Names of the embedded columns, e.g. ``y0[k]``, ``y0[k-1]``, ``u0[k-1]``."""
        lag = lambda j: "k" if j == 0 else f"k-{j}"  # noqa: E731
        out = [f"y{i}[{lag(j)}]" for j in range(self.delays + 1) for i in range(n_y)]
        if self.controls:
            out += [f"u{i}[{lag(j)}]" for j in range(1, self.delays + 1) for i in range(n_u)]
        return out

    def __repr__(self):
        return f"TimeDelay(delays={self.delays}, controls={self.controls})"
