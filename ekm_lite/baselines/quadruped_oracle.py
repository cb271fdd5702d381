"""The quadruped's physical ceiling: the true simulator from the true state, joints off by delta.

Restarting the true simulator from a window's saved state with its joint angles off by delta,
and driving it with the window's future controls, tells how long a horizon such precision can
buy at best (delta = 0: the run itself, bit for bit). :meth:`OracleQuadruped.ceiling_windows`
saves PyBullet's state at each held-out window's last observation; :func:`_restart` runs
controls from such a state.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ekm_lite._checks import as_float_array, check_bounds, check_predict_inputs
from ekm_lite.data import (
    _EVAL_SEED,
    _WINDOWS_PER_CHAIN,
    TrajectorySet,
    Windows,
    _heldout_layout,
    _make_windows,
)
from ekm_lite.systems.quadruped import Quadruped, Trajectory, _pybullet, _silent_output
from ekm_lite.systems.quadruped_data import _chain_seeds


@dataclass(frozen=True)
class SavedWindows(Windows):
    """Held-out windows with the simulator's state saved at each window's last observation.

    Made by :meth:`~ekm_lite.baselines.OracleQuadruped.ceiling_windows`; the oracle restarts the
    simulator from these states.

    Attributes:
        states: B ``.bullet`` files as bytes, the state right after observing y_T.
        tipped: (B, T+n+1) True where the run is upside down, over each window's steps.
        system: the simulator that saved the states (restore them into the same one).
    """

    states: tuple[bytes, ...] = ()
    tipped: np.ndarray | None = None
    system: Quadruped | None = None

    def subset(self, index) -> SavedWindows:
        """The windows selected by ``index`` (a slice, integer array or boolean mask)."""
        picked = np.arange(len(self))[index]
        return SavedWindows(self.y_hist[index], self.u_hist[index], self.u_future[index],
                            self.head[index], tuple(self.states[i] for i in np.atleast_1d(picked)),
                            None if self.tipped is None else self.tipped[index], self.system)


class OracleQuadruped:
    """The true quadruped from each window's saved state, its 12 joint angles off by +- delta.

    Follows the ``predict(y_hist, u_hist, u_future)`` convention with history 0: a window is
    recognized by its last observation y_T, which must be one of the windows it was built with
    (any subset or order of them, as :meth:`Windows.predict <ekm_lite.data.Windows.predict>`
    passes them). Each window's signs are drawn from ``(seed, its index in windows)``, so they
    do not depend on the batch. Cost: one simulated step per predicted step.

    Args:
        windows: windows with saved states, from :meth:`ceiling_windows`.
        delta: radians added to each actuated joint angle, with a random sign (0: the run).
        seed: seed of the signs.
        every_step: add fresh +- delta offsets before every predicted step, not only before
            the first.

    Raises:
        ValueError: delta < 0 or not finite; TypeError: windows without saved states.

    Example (skipped by the doctests, which also run without pybullet):
        >>> from ekm_lite.systems import Quadruped
        >>> sim = Quadruped(deterministic_pairs=True)
        >>> windows = OracleQuadruped.ceiling_windows(sim, 2, horizon=3)  # doctest: +SKIP
        >>> windows.predict(OracleQuadruped(windows, 1e-2)).shape  # doctest: +SKIP
        (2, 3, 1)
    """

    history = 0
    outputs = ("com_height",)

    def __init__(self, windows: SavedWindows, delta: float = 0.0, seed: int = 0,
                 every_step: bool = False):
        if not isinstance(windows, SavedWindows) or len(windows.states) != len(windows):
            raise TypeError("OracleQuadruped needs windows that carry their saved simulator "
                            "states: OracleQuadruped.ceiling_windows(...)")
        if not (np.isfinite(delta) and delta >= 0):
            raise ValueError(f"delta must be finite and >= 0, got {delta}")
        self.windows, self.delta, self.seed = windows, float(delta), seed
        self.every_step = bool(every_step)
        last = windows.y_hist[:, -1].astype(np.float32)  # (B, n_y): how a window is recognized
        self._index = {row.tobytes(): i for i, row in enumerate(last)}
        if len(self._index) != len(windows):
            raise ValueError("two windows share their last observation; cannot tell them apart")

    @staticmethod
    def ceiling_windows(sim: Quadruped | None = None, n_windows: int | None = None,
                        horizon: int | None = None, max_history: int | None = None,
                        seed: int = _EVAL_SEED) -> SavedWindows:
        """Held-out windows that carry the simulator state at each window's last observation.

        Laid out as ``heldout_windows("quadruped", ...)`` lays out its windows (the same
        defaults; the first ``n_windows`` when that is not a multiple of 20): chain k of 20
        windows is the k-th chain of ``sim.dataset(..., seed=seed)``, simulated again here. The
        simulator must sort its overlapping pairs, so the windows are not those of
        ``Quadruped()`` itself.

        Args:
            sim: the simulator (default ``Quadruped(deterministic_pairs=True)``).

        Raises:
            ValueError: n_windows < 1, horizon < 1, max_history < 0, seed 0 (the training
                data's seed), or ``deterministic_pairs`` off (the states would not restore
                bit for bit).

        Example (skipped by the doctests, which also run without pybullet):
            >>> sim = Quadruped(deterministic_pairs=True)
            >>> windows = OracleQuadruped.ceiling_windows(sim, 2, horizon=3,
            ...                                           max_history=1)  # doctest: +SKIP
            >>> windows.y_hist.shape, windows.head.shape, len(windows.states)  # doctest: +SKIP
            ((2, 2, 35), (2, 3, 1), 2)
        """
        sim = Quadruped(deterministic_pairs=True) if sim is None else sim
        layout = _heldout_layout("quadruped", n_windows, horizon, max_history, seed)
        if not sim.deterministic_pairs:
            raise ValueError("saved states continue bit for bit only when PyBullet sorts its "
                             "overlapping pairs: use Quadruped(deterministic_pairs=True, ...)")
        span = layout.span
        parts = []
        for k, child in enumerate(_chain_seeds(layout.seed, layout.n_chains)):
            count = min(_WINDOWS_PER_CHAIN, layout.n_windows - k * _WINDOWS_PER_CHAIN)
            burn, u = sim._random_controls(layout.chain_length, child)  # the dataset's chain k
            saves = {i * span + layout.max_history for i in range(count)}
            states = []
            with tempfile.TemporaryDirectory(prefix="ekm-lite-bullet-") as tmp:
                path = str(Path(tmp) / "state.bullet")

                def save(step, client, robot, path=path, saves=saves, states=states):
                    if step in saves:
                        client.saveBullet(path)
                        states.append(Path(path).read_bytes())

                traj = sim._session(u[: count * span], burn, after_observe=save)
            data = TrajectorySet(traj.y[None], traj.u[None],
                                 traj.com[None, :, None].astype(np.float32), ("com_height",))
            w = _make_windows(data, layout.max_history, layout.horizon)
            tipped = traj.tipped[np.arange(count)[:, None] * span + np.arange(span)]  # (W, span)
            parts.append((w, states, tipped))
        return SavedWindows(
            y_hist=np.concatenate([w.y_hist for w, _, _ in parts]),
            u_hist=np.concatenate([w.u_hist for w, _, _ in parts]),
            u_future=np.concatenate([w.u_future for w, _, _ in parts]),
            head=np.concatenate([w.head for w, _, _ in parts]),
            states=tuple(s for _, states, _ in parts for s in states),
            tipped=np.concatenate([t for _, _, t in parts]),
            system=sim)

    def offsets(self, index: int, n_steps: int = 1) -> np.ndarray:
        """The joint-angle offsets of window ``index``, +- delta each: (12,), or with
        ``every_step`` (n_steps, 12), one row before each predicted step (the first row is the
        (12,) offsets of the start-only oracle)."""
        rng = np.random.default_rng([self.seed, index])
        signs = rng.choice([-1.0, 1.0], size=(n_steps if self.every_step else 1, 12))
        return self.delta * (signs if self.every_step else signs[0])

    def predict(self, y_hist, u_hist, u_future) -> np.ndarray:
        """COM heights at steps T+1..T+n: (B, 1, 35), (B, 0, 12), (B, n, 12) -> (B, n, 1).

        Raises:
            ValueError: bad shapes or controls, or a window whose y_T matches no saved state.
        """
        y_hist, _, u_future = check_predict_inputs(
            y_hist, u_hist, u_future, 0, len(Quadruped.observation_names), 12, (-1.0, 1.0))
        rows = []
        for b, y_last in enumerate(y_hist[:, -1].astype(np.float32)):  # (n_y,) each
            i = self._index.get(y_last.tobytes())
            if i is None:
                raise ValueError(f"window {b} is none of the oracle's windows (its last "
                                 "observation matches no saved state)")
            run = _restart(self.windows.system, self.windows.states[i], u_future[b],
                           self.offsets(i, len(u_future[b])))
            rows.append(run.com[1:])  # (n,)
        return np.stack(rows)[..., None]  # (B, n, 1)

    def __repr__(self):
        every = ", every step" if self.every_step else ""
        return f"OracleQuadruped(delta={self.delta:g}{every}, {len(self.windows)} windows)"


def _restart(sim: Quadruped, state: bytes, controls, joint_offsets=None) -> Trajectory:
    """Run controls (n_steps, 12) from a saved state, its 12 joint angles shifted.

    The state is restored into a fresh client of ``sim`` through a temporary file. With no
    offsets and ``deterministic_pairs`` on, every observation after the first is bit for bit
    the run that saved the state.

    Args:
        state: the bytes of a ``.bullet`` file saved by ``sim``, for example
            ``OracleQuadruped.ceiling_windows(sim, ...).states[i]``.
        controls: (n_steps, 12) controls in [-1, 1], held for ``dt`` each.
        joint_offsets: (12,) radians added to the actuated joint angles once, before the
            first observation (in the order of ``Quadruped.actuated_joints``; velocities
            kept); or (n_steps, 12), a state error made at every step: row 0 as a (12,)
            offset, row k > 0 added after observation k, before step k (so that each
            observation shows the error carried from earlier steps); or None.

    Returns:
        A :class:`~ekm_lite.systems.quadruped.Trajectory` of n_steps + 1 states, the restored
        one first.

    Raises:
        ValueError: bad controls or offsets, or bytes PyBullet cannot restore.
    """
    u = as_float_array("controls", controls, 2, sim.n_u)
    check_bounds("controls", u, -1.0, 1.0,
                 context=" (the quadruped's controls are scaled to [-1, 1])")
    if not isinstance(state, bytes) or not state:
        raise ValueError(f"state must be the bytes of a .bullet file, got {type(state)}")
    offsets = np.zeros((0, sim.n_u))
    if joint_offsets is not None:
        offsets = np.asarray(joint_offsets)
        if offsets.ndim == 1:
            offsets = as_float_array("joint_offsets", offsets, 1, sim.n_u)[None]  # (1, 12)
        else:
            offsets = as_float_array("joint_offsets", offsets, 2, sim.n_u)  # (n_steps, 12)
            if len(offsets) != len(u):
                raise ValueError(f"joint_offsets of shape (n_steps, 12) need one row per "
                                 f"control: {len(offsets)} rows for {len(u)} controls")
    with tempfile.TemporaryDirectory(prefix="ekm-lite-bullet-") as tmp:
        path = Path(tmp) / "state.bullet"
        path.write_bytes(state)

        def prepare(client, robot):
            _restore(client, str(path))
            if len(offsets):
                _shift_joints(client, robot, offsets[0])

        def carry(step, client, robot):  # observation k shows the error carried to it
            if 0 < step < len(offsets) and offsets[step].any():
                _shift_joints(client, robot, offsets[step])

        return sim._session(u, prepare=prepare, after_observe=carry)


def _shift_joints(client, robot, offsets: np.ndarray) -> None:
    """Add ``offsets`` (12,) to the actuated joint angles, keeping their speeds."""
    for j, offset in zip(Quadruped.actuated_joints, offsets, strict=True):
        q, dq = client.getJointState(robot, j)[:2]
        client.resetJointState(robot, j, q + offset, dq)


def _restore(client, path: str) -> None:
    """Restore a ``.bullet`` file into ``client``, or raise a ValueError."""
    pybullet, _, _ = _pybullet()
    try:
        with _silent_output(1):
            client.restoreState(fileName=path)
    except pybullet.error as err:
        raise ValueError("PyBullet could not restore the saved state (not a .bullet file of "
                         "this simulator?)") from err
