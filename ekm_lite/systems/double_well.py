"""A forced, damped particle in the double-well potential U(x) = (1 - x^2)^2.

The paper (Spanbauer & Hunter, "Extended Koopman Models", section "Particle in a double-well
potential") integrates x'' = 4x(1 - x^2) + c with ten forward-Euler substeps per timestep of
dt = 0.1, updating the velocity first and multiplying it by 0.99**(1/10) each substep, then the
position with the new velocity. This module implements exactly that scheme, once, for numpy
arrays and torch tensors alike (the arithmetic is written with operators both support).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from tqdm import tqdm

from ekm_lite._checks import as_float_array, check_batch, check_bounds, check_chains
from ekm_lite.data import TrajectorySet, _cached

_DATA_VERSION = 1  # bump when the generator changes, so old caches are not reused


def _euler_substep(x, v, c, h: float, decay: float):
    """One Euler substep of the paper's scheme, (x, v) -> (x', v').

    Written with operators only, so it runs on floats, numpy arrays, torch tensors and CasADi
    symbols alike (the reference NMPC builds its exact model from it).

    Args:
        x, v: position and velocity.
        c: the force.
        h: the substep, dt / substeps.
        decay: the damping factor per substep, decay ** (1 / substeps).
    """
    v = (v + h * (4.0 * x * (1.0 - x * x) + c)) * decay  # velocity first, then damping
    x = x + h * v  # position with the new velocity
    return x, v


@dataclass(frozen=True)
class DoubleWell:
    """The paper's double-well particle with a bounded control force.

    Attributes:
        dt: one timestep in seconds (the paper: 0.1).
        substeps: forward-Euler substeps per timestep (the paper: 10).
        decay: velocity factor per timestep (the paper: 0.99), applied as decay**(1/substeps)
            in every substep.
        u_max: controls are uniform in [-u_max, u_max] (the paper's Figure 2: 5); ``simulate``
            rejects forces outside this box.

    Example:
        >>> import numpy as np
        >>> well = DoubleWell()
        >>> states = well.simulate(np.array([[-1.0, 0.0]]), np.zeros((1, 3, 1)))
        >>> states.shape
        (1, 4, 2)
    """

    dt: float = 0.1
    substeps: int = 10
    decay: float = 0.99
    u_max: float = 5.0

    # ----------------------------------------------------------------- the physics
    @staticmethod
    def potential(x):
        """U(x) = (1 - x^2)^2: minima at x = +-1, a barrier of height 1 at x = 0."""
        return (1.0 - x * x) ** 2

    @staticmethod
    def force(x, c=0.0):
        """-U'(x) + c = 4x(1 - x^2) + c."""
        return 4.0 * x * (1.0 - x * x) + c

    @property
    def damping_rate(self) -> float:
        """Continuous damping rate implied by the scheme, -ln(decay) / dt (about 0.1005 1/s)."""
        return -math.log(self.decay) / self.dt

    def vector_field(self, state, u):
        """Continuous-time dynamics d[x, v]/dt = [v, 4x(1 - x^2) + c - gamma v].

        ``gamma`` is :attr:`damping_rate`, so a baseline built on this field models the same
        dissipation as the discrete scheme. Works on numpy arrays or torch tensors.

        Args:
            state: (..., 2) positions and velocities.
            u: (..., 1) control forces.
        """
        x, v = state[..., 0], state[..., 1]
        dv = self.force(x, u[..., 0]) - self.damping_rate * v
        stack = np.stack if isinstance(state, np.ndarray) else _torch_stack
        return stack([v, dv], -1)

    # ----------------------------------------------------------------- simulation
    def _advance(self, x, v, c):
        h, decay = self.dt / self.substeps, self.decay ** (1.0 / self.substeps)
        for _ in range(self.substeps):
            x, v = _euler_substep(x, v, c, h, decay)
        return x, v

    def _check(self, state0, controls, state_name: str = "state0"):
        state0 = as_float_array(state_name, state0, 2, 2)
        controls = as_float_array("controls", controls, 3, 1)
        check_batch((state_name, "controls"), (state0, controls))
        check_bounds("controls", controls, -self.u_max, self.u_max)
        return state0, controls

    def step(self, state, u) -> np.ndarray:
        """Advance one timestep: ``state`` (B, 2), ``u`` (B, 1) -> (B, 2)."""
        state, u = self._check(state, np.asarray(u, dtype=float)[:, None], "state")
        x, v = self._advance(state[:, 0], state[:, 1], u[:, 0, 0])
        return np.stack([x, v], -1)

    def simulate(self, state0, controls, progress: bool = False) -> np.ndarray:
        """Simulate B trajectories under piecewise-constant forces.

        Args:
            state0: (B, 2) initial [x, v].
            controls: (B, N, 1) forces, each held for one timestep.
            progress: show a tqdm progress bar over the N steps.

        Returns:
            (B, N + 1, 2) float64 states, the initial state included.

        Raises:
            ValueError: wrong shapes or batch sizes, NaN / inf, or forces outside +-u_max.
        """
        state0, controls = self._check(state0, controls)
        n_steps = controls.shape[1]
        states = np.empty((state0.shape[0], n_steps + 1, 2))
        states[:, 0] = state0
        x, v = state0[:, 0].copy(), state0[:, 1].copy()
        for k in tqdm(range(n_steps), disable=not progress, desc="double well", unit="step"):
            x, v = self._advance(x, v, controls[:, k, 0])
            states[:, k + 1, 0], states[:, k + 1, 1] = x, v
        return states

    def simulate_torch(self, state0, controls):
        """Differentiable torch version of :meth:`simulate` (any float dtype and device).

        Args:
            state0: (B, 2) tensor. controls: (B, N, 1) tensor.

        Returns:
            (B, N + 1, 2) tensor in the dtype of ``state0``.
        """
        import torch

        if state0.ndim != 2 or state0.shape[-1] != 2:
            raise ValueError(f"state0 must have shape (B, 2), got {tuple(state0.shape)}")
        if controls.ndim != 3 or controls.shape[-1] != 1 or controls.shape[0] != state0.shape[0]:
            raise ValueError(
                f"controls must have shape (B={state0.shape[0]}, N, 1), got {tuple(controls.shape)}"
            )
        if not (torch.isfinite(state0).all() and torch.isfinite(controls).all()):
            raise ValueError("state0 and controls must be finite")
        x, v = state0[:, 0], state0[:, 1]
        out = [state0]
        for k in range(controls.shape[1]):
            x, v = self._advance(x, v, controls[:, k, 0])
            out.append(torch.stack([x, v], -1))
        return torch.stack(out, 1)

    # ----------------------------------------------------------------- state from history
    def recover_state(self, y_hist, u_hist, iterations: int = 30) -> np.ndarray:
        """Recover the full state [x_T, v_T] from observed positions, using the exact map.

        Solves x_T = step(x_{T-1}, v_{T-1}, u_{T-1})[0] for the unknown v_{T-1} by Newton's
        method (the tangent is propagated through the substeps), then steps once more for v_T.
        This is what a controller or an "oracle" with the true model can know from the same
        history a learned model sees.

        Args:
            y_hist: (B, T+1, 1) positions x_0..x_T, T >= 1.
            u_hist: (B, T, 1) forces u_0..u_{T-1}.

        Returns:
            (B, 2) float64 state at time T.
        """
        y_hist = as_float_array("y_hist", y_hist, 3, 1)
        u_hist = as_float_array("u_hist", u_hist, 3, 1)
        check_batch(("y_hist", "u_hist"), (y_hist, u_hist))
        if y_hist.shape[1] < 2 or u_hist.shape[1] != y_hist.shape[1] - 1:
            raise ValueError(
                "recover_state needs y_hist (B, T+1, 1) and u_hist (B, T, 1) with T >= 1, got "
                f"{y_hist.shape} and {u_hist.shape}"
            )
        x0, x1, c = y_hist[:, -2, 0], y_hist[:, -1, 0], u_hist[:, -1, 0]
        h, decay = self.dt / self.substeps, self.decay ** (1.0 / self.substeps)
        v0 = (x1 - x0) / self.dt  # finite-difference guess
        for _ in range(iterations):
            x, v, dx, dv = x0, v0, np.zeros_like(x0), np.ones_like(x0)
            for _ in range(self.substeps):  # tangent of the substep, d/dv0
                dv = (dv + h * (4.0 - 12.0 * x * x) * dx) * decay
                x, v = _euler_substep(x, v, c, h, decay)
                dx = dx + h * dv
            residual = x - x1
            v0 = v0 - residual / dx
            if np.max(np.abs(residual)) < 1e-14:
                break
        x, v = self._advance(x0, v0, c)
        return np.stack([x1, v], -1)

    # ----------------------------------------------------------------- data
    def random_controls(self, rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
        """Uniformly random forces in [-u_max, u_max] of the given shape (..., 1)."""
        return rng.uniform(-self.u_max, self.u_max, size=shape)

    def dataset(
        self,
        n_steps: int = 500_000,
        n_chains: int = 50,
        seed: int = 0,
        burn_in: int = 200,
        cache: bool = True,
        progress: bool = True,
    ) -> TrajectorySet:
        """The paper's training data: ``n_steps`` steps of uniformly random forcing.

        The steps are simulated as ``n_chains`` independent chains of ``n_steps // n_chains``
        steps each (vectorized, so 500,000 steps take seconds), every chain started at rest in
        a random well and run ``burn_in`` steps before recording. Observations are positions;
        the head holds the position and, for models that want it, the velocity.

        Args:
            n_steps: total recorded steps over all chains (a multiple of ``n_chains``).
            n_chains: independent chains.
            seed: seed of the numpy generator (training uses 0; held-out data other seeds).
            burn_in: steps simulated and discarded at the start of every chain.
            cache: load from / store to the on-disk cache (``$EKM_LITE_CACHE`` or
                ``~/.cache/ekm_lite``).
            progress: show a progress bar while simulating.

        Returns:
            A :class:`~ekm_lite.data.TrajectorySet` with ``y`` (C, L+1, 1), ``u`` (C, L, 1),
            ``head`` (C, L+1, 2) = [x, v], L = n_steps // n_chains.
        """
        check_chains(n_steps, n_chains)
        if burn_in < 0:
            raise ValueError(f"burn_in must be >= 0, got {burn_in}")
        params = dict(
            system="double_well", **asdict(self), n_steps=n_steps, n_chains=n_chains,
            seed=seed, burn_in=burn_in, version=_DATA_VERSION,
        )

        def make() -> TrajectorySet:
            rng = np.random.default_rng(seed)
            length = n_steps // n_chains
            state0 = np.stack([rng.choice([-1.0, 1.0], n_chains), np.zeros(n_chains)], -1)
            controls = self.random_controls(rng, (n_chains, burn_in + length, 1))
            states = self.simulate(state0, controls, progress=progress)[:, burn_in:]
            return TrajectorySet(
                y=states[..., :1], u=controls[:, burn_in:], head=states,
                head_names=("x", "v"), params=params,
            )

        return _cached(params, make) if cache else make()


@dataclass(frozen=True)
class _RestStarts:
    """Low-amplitude forcing from rest: the states a controller of the double well visits.

    The paper's data (``|u| <= 5`` after a burn-in) almost never holds still. Every chain here
    starts at rest at a uniformly random position in [-x_range, x_range], without burn-in,
    under forces uniform in [-u_max, u_max]. Mixed into the paper's data
    (:func:`_control_dataset`), it trains models for MPC; its held-out windows
    (``evaluate.heldout_windows(system=_RestStarts())``) score predictions from rest.

    Attributes:
        well: the system.
        u_max: force amplitude.
        x_range: start positions are uniform in [-x_range, x_range].
    """

    well: DoubleWell = DoubleWell()
    u_max: float = 1.0
    x_range: float = 1.5

    def dataset(self, n_steps: int, n_chains: int, seed: int, cache: bool = True,
                progress: bool = False) -> TrajectorySet:
        """``n_chains`` chains of ``n_steps // n_chains`` steps from rest (see the class)."""
        check_chains(n_steps, n_chains)
        params = dict(system="double_well_rest", **asdict(self.well), u_max_rest=self.u_max,
                      x_range=self.x_range, n_steps=n_steps, n_chains=n_chains, seed=seed,
                      version=_DATA_VERSION)

        def make() -> TrajectorySet:
            rng = np.random.default_rng(seed)
            length = n_steps // n_chains
            state0 = np.stack([rng.uniform(-self.x_range, self.x_range, n_chains),
                               np.zeros(n_chains)], -1)
            controls = rng.uniform(-self.u_max, self.u_max, (n_chains, length, 1))
            states = self.well.simulate(state0, controls, progress=progress)
            return TrajectorySet(y=states[..., :1], u=controls, head=states,
                                 head_names=("x", "v"), params=params)

        return _cached(params, make) if cache else make()


def _control_dataset(n_steps: int = 500_000, seed: int = 0, rest_share: float = 0.5,
                    rest_chain: int = 500, cache: bool = True) -> TrajectorySet:
    """Training data for control models: the paper's data mixed with :class:`_RestStarts`.

    Args:
        n_steps: total steps.
        seed: data seed (the paper part uses ``seed``, the rest starts ``seed + 1000``).
        rest_share: share of the steps that start from rest with ``|u| <= 1``.
        rest_chain: length of each rest-start chain (short: many starts from rest).

    Returns:
        A :class:`~ekm_lite.data.TrajectorySet` whose chains are ``rest_chain`` steps long.
    """
    n_rest = int(round(n_steps * rest_share / rest_chain)) * rest_chain
    n_paper = n_steps - n_rest
    if n_paper % rest_chain or n_paper < 0:
        raise ValueError(f"n_steps {n_steps} and rest_share {rest_share} must leave a multiple "
                         f"of rest_chain ({rest_chain}) steps for each part")
    parts = []
    if n_paper:
        paper = DoubleWell().dataset(n_steps=n_paper, n_chains=50, seed=seed, cache=cache,
                                     progress=False)
        L = rest_chain  # cut the paper's long chains into pieces of the same length
        k = paper.u.shape[1] // L
        y = paper.y[:, : k * L + 1]
        parts.append(TrajectorySet(
            np.concatenate([y[:, i * L: (i + 1) * L + 1] for i in range(k)]),
            np.concatenate([paper.u[:, i * L: (i + 1) * L] for i in range(k)]),
            np.concatenate([paper.head[:, i * L: (i + 1) * L + 1] for i in range(k)]),
            paper.head_names, paper.params))
    if n_rest:
        parts.append(_RestStarts().dataset(n_rest, n_rest // rest_chain, seed + 1000,
                                          cache=cache))
    params = dict(system="double_well_control", n_steps=n_steps, seed=seed,
                  rest_share=rest_share, rest_chain=rest_chain,
                  parts=[p.params for p in parts])
    return TrajectorySet(np.concatenate([p.y for p in parts]),
                         np.concatenate([p.u for p in parts]),
                         np.concatenate([p.head for p in parts]), ("x", "v"), params)


def _torch_stack(tensors, dim):
    import torch

    return torch.stack(tensors, dim)
