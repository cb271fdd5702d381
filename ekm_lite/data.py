"""Trajectories, the (history, future) windows every model trains and is judged on, and a cache.

The convention shared by the whole project: a trajectory is observations y_0, y_1, ... and
controls u_0, u_1, ..., where y_{k+1} is observed after applying u_k for one timestep. A window
that starts at step s with history T and horizon n holds ::

    y_hist   = y_s .. y_{s+T}           (T+1, n_y)
    u_hist   = u_s .. u_{s+T-1}         (T,   n_u)
    u_future = u_{s+T} .. u_{s+T+n-1}   (n,   n_u)
    head     = h_{s+T+1} .. h_{s+T+n}   (n,   n_head)   the supervised quantities

and a predictor maps the first three to predictions of the head's leading outputs.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import warnings
import zipfile
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class TrajectorySet:
    """C trajectories of equal length L.

    Attributes:
        y: (C, L+1, n_y) observations.
        u: (C, L, n_u) controls; u[:, k] acts between y[:, k] and y[:, k+1].
        head: (C, L+1, n_head) supervised quantities (predicted outputs first).
        head_names: names of the head's columns.
        params: how the data was made (system, seed, sizes); the cache key.
    """

    y: np.ndarray
    u: np.ndarray
    head: np.ndarray
    head_names: tuple[str, ...]
    params: dict = field(default_factory=dict)

    def __post_init__(self):
        c, steps = self.u.shape[:2]
        if self.y.shape[:2] != (c, steps + 1) or self.head.shape[:2] != (c, steps + 1):
            raise ValueError(
                f"inconsistent shapes: y {self.y.shape}, u {self.u.shape}, head {self.head.shape}"
            )
        if self.head.shape[2] != len(self.head_names):
            raise ValueError(f"head has {self.head.shape[2]} columns, names {self.head_names}")

    @property
    def n_steps(self) -> int:
        """Total number of control steps over all trajectories."""
        return int(self.u.shape[0] * self.u.shape[1])


@dataclass(frozen=True)
class Windows:
    """B windows under the project's convention (see the module docstring)."""

    y_hist: np.ndarray  # (B, T+1, n_y)
    u_hist: np.ndarray  # (B, T, n_u)
    u_future: np.ndarray  # (B, n, n_u)
    head: np.ndarray  # (B, n, n_head)

    def __len__(self) -> int:
        return self.y_hist.shape[0]

    def subset(self, index) -> Windows:
        """The windows selected by ``index`` (a slice, integer array or boolean mask)."""
        return Windows(self.y_hist[index], self.u_hist[index], self.u_future[index],
                       self.head[index])

    def predict(self, predictor) -> np.ndarray:
        """``predictor.predict`` on every window: (B, n, n_out).

        The windows are cut for the longest history of any predictor scored on them; one with
        a shorter history T sees the last T + 1 observations and T controls of each.

        Raises:
            ValueError: the predictor needs a longer history than the windows hold.
        """
        T, H = predictor.history, self.u_hist.shape[1]
        if T > H:
            raise ValueError(f"predictor needs history {T}, the windows hold only {H}")
        return predictor.predict(self.y_hist[:, H - T:], self.u_hist[:, H - T:], self.u_future)


def _window_starts(length: int, history: int, horizon: int, stride: int | None = None
                   ) -> np.ndarray:
    """Start indices of windows in a trajectory of ``length`` steps (``length + 1`` samples).

    With ``stride=None`` the windows do not overlap at all: stride = history + horizon + 1, so no
    observation belongs to two windows.
    """
    span = history + horizon  # steps a window covers
    if history < 0 or horizon < 1:
        raise ValueError(f"need history >= 0 and horizon >= 1, got {history}, {horizon}")
    stride = span + 1 if stride is None else stride
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    return np.arange(0, length - span + 1, stride)


def _window_index(starts, history: int, horizon: int = 0):
    """The time indices of the windows that start at ``starts`` (W,): ``(obs, ctl)``.

    The one place a window is sliced, under the module's convention: ``obs`` (W, T+n+1) indexes
    the observations y_s..y_{s+T+n} of each window and ``ctl`` (W, T+n) its controls
    u_s..u_{s+T+n-1}, so ``obs[:, :T+1]`` is the history's observations and ``obs[:, T+1:]``
    the predicted steps, ``ctl[:, :T]`` the history's controls and ``ctl[:, T:]`` the future
    ones. ``horizon=0`` gives the history alone.

    Args:
        starts: start steps, a numpy array or a torch tensor; the indices are of the same kind
            (and on the same device).
        history: T.
        horizon: n.

    Example:
        >>> obs, ctl = _window_index(np.array([0, 10]), history=2, horizon=3)
        >>> obs[1].tolist(), ctl[1].tolist()
        ([10, 11, 12, 13, 14, 15], [10, 11, 12, 13, 14])
    """
    span = history + horizon
    if isinstance(starts, np.ndarray):
        steps = np.arange(span + 1)
    else:  # a torch tensor (this module does not import torch otherwise)
        import torch

        steps = torch.arange(span + 1, device=starts.device)
    obs = starts[:, None] + steps  # (W, T+n+1)
    return obs, obs[:, :span]


def _make_windows(
    data: TrajectorySet, history: int, horizon: int, stride: int | None = None
) -> Windows:
    """Cut every trajectory of ``data`` into windows (non-overlapping when ``stride`` is None)."""
    starts = _window_starts(data.u.shape[1], history, horizon, stride)
    if starts.size == 0:
        raise ValueError(
            f"trajectories of {data.u.shape[1]} steps are too short for history {history} "
            f"+ horizon {horizon}"
        )
    obs, ctl = _window_index(starts, history, horizon)  # (W, T+n+1), (W, T+n)

    def gather(a: np.ndarray, idx: np.ndarray) -> np.ndarray:  # (C, L, d) -> (C*W, len, d)
        return a[:, idx].reshape(-1, idx.shape[1], a.shape[-1])

    u = gather(data.u, ctl)
    return Windows(
        y_hist=gather(data.y, obs[:, : history + 1]),
        u_hist=u[:, :history],
        u_future=u[:, history:],
        head=gather(data.head, obs[:, history + 1:]),
    )


# ---------------------------------------------------------------------- the on-disk cache
def _cache_dir() -> Path:
    """Where generated data is cached: ``$EKM_LITE_CACHE`` or ``~/.cache/ekm_lite``."""
    return Path(os.environ.get("EKM_LITE_CACHE", Path.home() / ".cache" / "ekm_lite"))


def _cache_key(params: dict) -> str:
    """A short stable hash of JSON-serializable parameters."""
    text = json.dumps(params, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _atomic_write(path: Path, write: Callable[[Path], None]) -> None:
    """Call ``write(tmp)`` on a temporary file beside ``path``, then rename it into place.

    A crash or interruption never leaves a half-written ``path`` behind.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    os.close(fd)
    try:
        write(Path(tmp))
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes files private; give the usual mode
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def _save_trajectories(path: Path, data: TrajectorySet) -> None:
    """Store ``data`` as a compressed ``.npz`` file, atomically (:func:`_cached` reads it)."""

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            np.savez_compressed(
                f, y=data.y, u=data.u, head=data.head,
                head_names=np.array(data.head_names), params=np.array(json.dumps(data.params)),
            )

    _atomic_write(path, write)


def _trajectories(f) -> TrajectorySet:
    return TrajectorySet(
        y=f["y"], u=f["u"], head=f["head"],
        head_names=tuple(str(n) for n in f["head_names"]),
        params=json.loads(str(f["params"])),
    )


# what reading a truncated or corrupt .npz file raises
_UNREADABLE = (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile)


def _readable_npz(path: Path, keys: Iterable[str]) -> dict[str, np.ndarray] | None:
    """The arrays ``keys`` of an .npz cache file, fully read; None if it is missing.

    A file that exists but cannot be read (truncated, corrupt, missing a key) is reported with
    a warning that names it and is removed, so the caller regenerates it.
    """
    path = Path(path)
    if not path.exists():
        return None
    try:
        with np.load(path) as f:
            return {k: f[k] for k in keys}  # reading each member checks its CRC
    except _UNREADABLE as error:
        warnings.warn(f"cache file {path} cannot be read ({type(error).__name__}: {error}); "
                      "it is removed and generated again", RuntimeWarning, stacklevel=2)
        path.unlink(missing_ok=True)
        return None


def _cached(params: dict, make: Callable[[], TrajectorySet]) -> TrajectorySet:
    """Return the cached trajectories for ``params``, generating and storing them if missing.

    An unreadable cache file is reported (a warning with its path) and generated again.
    """
    path = _cache_dir() / f"{params.get('system', 'data')}-{_cache_key(params)}.npz"
    stored = _readable_npz(path, ("y", "u", "head", "head_names", "params"))
    if stored is not None:  # read once: the arrays it checked are the data
        data = _trajectories(stored)
        if data.params == json.loads(json.dumps(params, default=str)):
            return data  # a file for other parameters (a hash collision) is regenerated
    data = make()
    _save_trajectories(path, data)
    return data


# ---------------------------------------------------------------------- the held-out layout
_EVAL_SEED = 1  # the training data use seed 0; held-out data never do
_WINDOWS_PER_CHAIN = 20


@dataclass(frozen=True)
class _HeldOut:
    """How held-out windows are laid out, for every system and every caller.

    ``n_windows`` windows, ``_WINDOWS_PER_CHAIN`` to a simulated run (a *chain*) of data seed
    ``seed``, back to back: window i of chain k starts at step ``i * span`` of that chain, holds
    the ``span = max_history + horizon + 1`` observations y_s..y_{s+T+n}, and no observation
    belongs to two windows. Only the last chain may hold fewer windows (the first
    ``n_windows`` of a whole number of chains).

    Raises:
        ValueError: n_windows < 1, horizon < 1, max_history < 0, or seed 0 (the training
            data's).
    """

    n_windows: int
    horizon: int
    max_history: int
    seed: int = _EVAL_SEED

    def __post_init__(self):
        if self.n_windows < 1 or self.horizon < 1 or self.max_history < 0:
            raise ValueError(f"need n_windows >= 1, horizon >= 1 and max_history >= 0, got "
                             f"{self.n_windows}, {self.horizon}, {self.max_history}")
        if self.seed == 0:
            raise ValueError("seed 0 generates the training data; held-out windows need "
                             "another seed")

    @property
    def span(self) -> int:
        """Observations a window holds; also the step from one window's start to the next."""
        return self.max_history + self.horizon + 1

    @property
    def n_chains(self) -> int:
        return -(-self.n_windows // _WINDOWS_PER_CHAIN)

    @property
    def chain_length(self) -> int:
        """Control steps of each chain: room for ``_WINDOWS_PER_CHAIN`` windows."""
        return _WINDOWS_PER_CHAIN * self.span


#: Each system's held-out windows as its cards score them.
_HELD_OUT = {"double_well": _HeldOut(n_windows=1000, horizon=200, max_history=8),
             "quadruped": _HeldOut(n_windows=400, horizon=120, max_history=8)}


def _heldout_layout(system: str, n_windows: int | None = None, horizon: int | None = None,
                    max_history: int | None = None, seed: int = _EVAL_SEED) -> _HeldOut:
    """The layout of ``system`` (a key of ``_HELD_OUT``) with the given fields changed."""
    if system not in _HELD_OUT:
        raise ValueError(f"no held-out layout for {system!r}: known {sorted(_HELD_OUT)}")
    base = _HELD_OUT[system]
    return _HeldOut(base.n_windows if n_windows is None else n_windows,
                    base.horizon if horizon is None else horizon,
                    base.max_history if max_history is None else max_history, seed)

