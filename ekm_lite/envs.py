"""Both systems as Gymnasium environments: ``DoubleWellEnv`` and ``QuadrupedEnv``.

Importing this module registers them with Gymnasium (``import ekm_lite`` alone does not import
Gymnasium), under the ids ``"ekm_lite/DoubleWell-v0"`` and ``"ekm_lite/Quadruped-v0"``::

    import gymnasium
    import ekm_lite.envs  # noqa: F401  (registers the ids)

    env = gymnasium.make("ekm_lite/DoubleWell-v0", c_max=1.0)
    # or, without the import: gymnasium.make("ekm_lite.envs:ekm_lite/DoubleWell-v0")

Each environment steps its simulator exactly as the simulator steps itself: a rollout through
``DoubleWellEnv`` is ``DoubleWell.simulate`` of the same forces, and one through
``QuadrupedEnv`` is ``Quadruped.simulate`` of the same controls and seed, bit for bit.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from ekm_lite._checks import as_float_array, check_bounds
from ekm_lite.systems.double_well import DoubleWell
from ekm_lite.systems.quadruped import Quadruped, _render

__all__ = ["DoubleWellEnv", "QuadrupedEnv"]

# The Gymnasium ids the two environments are registered under.
_DOUBLE_WELL_ID = "ekm_lite/DoubleWell-v0"
_QUADRUPED_ID = "ekm_lite/Quadruped-v0"


def _vector(name: str, value, size: int) -> np.ndarray:
    """``value`` as a finite float64 vector of ``size`` numbers (a scalar counts as one)."""
    return as_float_array(name, np.reshape(value, -1) if np.ndim(value) == 0 else value, 1, size)


def _steps(name: str, value) -> int | None:
    try:
        bad = value is not None and (isinstance(value, bool) or int(value) != value or value < 0)
    except (TypeError, ValueError):
        bad = True
    if bad:
        raise ValueError(f"{name} must be a non-negative integer or None, got {value!r}")
    return None if value is None else int(value)


class DoubleWellEnv(gymnasium.Env):
    """The paper's double well (:class:`~ekm_lite.systems.DoubleWell`) as an environment.

    The action is the force, held for one step of ``dt``: one number in [-c_max, c_max]
    (``normalize_action=True``: in [-1, 1], times ``c_max``). Actions up to 1e-9 outside the
    box are clipped onto it, as ``ekm_lite.mpc.run_closed_loop`` clips them; further out, or
    NaN, raise a ValueError. The observation is what a controller sees, the position x
    (float64, shape (1,)), or (x, v) with ``observe_velocity=True``. ``info["state"]`` is the
    full state (x, v) and ``info["force"]`` the force applied. An episode starts at ``state0``
    (default at rest at x = -1, the start of the control tasks ``ekm_lite.mpc.TASKS``), never
    terminates and is truncated after ``max_steps`` steps.

    The reward is minus the tasks' stage cost (``Task.cost`` of ``ekm_lite.mpc.TASKS``) of the step
    from k to k + 1: ``-[(x_{k+1} - target)^2 + 0.1 v_{k+1}^2 + 0.01 u_k^2]``, so minus the
    sum of an episode's rewards is the closed-loop cost J of :func:`ekm_lite.mpc.run_closed_loop`.

    Args:
        c_max: the force bound, at most ``well.u_max`` (default: ``well.u_max``).
        target: the position the reward asks for.
        state0: the start (x, v), or None for a seeded random start: x uniform in
            [-1.5, 1.5], at rest. ``reset(options={"state": (x, v)})`` overrides it once.
        max_steps: steps before ``truncated`` (None: never).
        observe_velocity: observe (x, v) instead of x.
        normalize_action: actions in [-1, 1] instead of forces.
        well: the simulator (default: the paper's).
        render_mode: None (the double well is not rendered).

    Example:
        >>> env = DoubleWellEnv(c_max=1.0, target=0.0)
        >>> obs, info = env.reset(seed=0)
        >>> obs, info["state"]
        (array([-1.]), array([-1.,  0.]))
        >>> obs, reward, terminated, truncated, info = env.step(np.array([1.0]))
        >>> round(float(obs[0]), 6), round(reward, 6), terminated, truncated
        (-0.994561, -1.000115, False, False)
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, c_max: float | None = None, target: float = 1.0,
                 state0: tuple[float, float] | None = (-1.0, 0.0), max_steps: int | None = 150,
                 observe_velocity: bool = False, normalize_action: bool = False,
                 well: DoubleWell | None = None, render_mode: str | None = None) -> None:
        if render_mode is not None:
            raise ValueError(f"DoubleWellEnv has no render modes, got {render_mode!r}")
        self.well = well or DoubleWell()
        self.c_max = float(self.well.u_max if c_max is None else c_max)
        if not 0.0 < self.c_max <= self.well.u_max:
            raise ValueError(f"c_max must lie in (0, u_max = {self.well.u_max}], got {c_max}")
        self.target = float(as_float_array("target", target, 0))
        self.state0 = None if state0 is None else _vector("state0", state0, 2)
        self.max_steps = _steps("max_steps", max_steps)
        self.observe_velocity, self.normalize_action = observe_velocity, normalize_action
        self.render_mode = None
        bound = 1.0 if normalize_action else self.c_max
        self.action_space = spaces.Box(-bound, bound, (1,), np.float64)
        self.observation_space = spaces.Box(-np.inf, np.inf, (2 if observe_velocity else 1,),
                                            np.float64)
        self._state: np.ndarray | None = None
        self._k = 0

    @property
    def state(self) -> np.ndarray:
        """The current state (x, v), a copy (raises before the first ``reset``)."""
        if self._state is None:
            raise RuntimeError("call reset() before reading the state")
        return self._state.copy()

    def _obs(self) -> np.ndarray:
        return self._state.copy() if self.observe_velocity else self._state[:1].copy()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode at ``options["state"]``, ``state0``, or a seeded random start.

        Returns:
            (observation, info) with ``info["state"]``, the state (x, v).
        """
        super().reset(seed=seed)
        options = options or {}
        if "state" in options:
            self._state = _vector('options["state"]', options["state"], 2)
        elif self.state0 is not None:
            self._state = self.state0.copy()
        else:
            self._state = np.array([self.np_random.uniform(-1.5, 1.5), 0.0])
        self._k = 0
        return self._obs(), {"state": self._state.copy()}

    def step(self, action) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply one force for ``dt``: the 5-tuple (obs, reward, terminated, truncated, info).

        Raises:
            ValueError: an action of the wrong size, NaN / inf, or outside the action box.
            RuntimeError: ``step`` before ``reset``.
        """
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        a = _vector("action", action, 1)
        bound = 1.0 if self.normalize_action else self.c_max
        check_bounds("action", a, -bound, bound, context=" (the action box)")
        force = float(np.clip(a[0], -bound, bound))
        if self.normalize_action:
            force *= self.c_max
        self._state = self.well.step(self._state[None], [[force]])[0]
        self._k += 1
        x, v = self._state
        reward = -((x - self.target) ** 2 + 0.1 * v * v + 0.01 * force * force)
        truncated = self.max_steps is not None and self._k >= self.max_steps
        return (self._obs(), float(reward), False, bool(truncated),
                {"state": self._state.copy(), "force": force})


class QuadrupedEnv(gymnasium.Env):
    """The paper's quadruped (:class:`~ekm_lite.systems.Quadruped`) in PyBullet.

    The observation is the simulator's 35 numbers y (float32, names in
    ``Quadruped.observation_names``, the COM height first); the action is the 12 controls in
    [-1, 1], each held for ``dt`` (rounded to float32 as the data store them). :meth:`reset`
    runs the seeded random burn-in of ``Quadruped.simulate``, so that an episode starts where a
    simulated trajectory starts. ``info["com"]`` is the whole-body COM height in m and
    ``info["tipped"]`` whether the body is upside down. The reward is
    ``-(com - target_height)^2`` (m^2) after each step; an episode terminates when the robot
    tips over and is truncated after ``max_steps`` steps. The env holds one PyBullet client
    (connected on the first ``reset``, rebuilt on later ones); ``close()`` disconnects it.

    Args:
        target_height: the COM height the reward asks for, in m (the middle of the band the
            data cover).
        max_steps: steps before ``truncated`` (None: never).
        render_mode: None, or "rgb_array" (``render()`` returns a TinyRenderer image).
        frame_size: (width, height) of a rendered image.
        **fields: the ``Quadruped`` fields (``dt``, ``joint_speed``, ``burn_in``, ...).

    Example:
        >>> env = QuadrupedEnv(joint_speed=4.0)
        >>> obs, info = env.reset(seed=0, options={"burn_in": 0})
        >>> obs.shape, obs.dtype, env.action_space.shape
        ((35,), dtype('float32'), (12,))
        >>> obs, reward, terminated, truncated, info = env.step(np.zeros(12))
        >>> sorted(info), terminated
        (['com', 'step', 'tipped'], False)
        >>> env.close()
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"]}

    def __init__(self, *, target_height: float = 0.17, max_steps: int | None = 120,
                 render_mode: str | None = None, frame_size: tuple[int, int] = (320, 240),
                 **fields: Any) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.system = Quadruped(**fields)
        self.target_height = float(as_float_array("target_height", target_height, 0))
        self.max_steps = _steps("max_steps", max_steps)
        self.render_mode, self.frame_size = render_mode, tuple(frame_size)
        self.metadata = {**self.metadata, "render_fps": 1.0 / self.system.dt}
        self.action_space = spaces.Box(-1.0, 1.0, (self.system.n_u,), np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf, (self.system.n_y,), np.float32)
        self._client = self._robot = self._masses = None
        self._k = 0

    @property
    def client(self):
        """The PyBullet ``BulletClient`` (None before the first ``reset`` and after ``close``)."""
        return self._client

    @property
    def robot(self) -> int | None:
        """The robot's body id in :attr:`client`."""
        return self._robot

    def _rebuild(self) -> None:
        """Empty the client and set it up as ``Quadruped.connect`` sets up a new one.

        A fresh setup, not ``restoreState``: without ``deterministic_pairs`` a restored state
        continues differently from a new client (PyBullet's pair cache is not part of it).
        """
        self._client.resetSimulation()
        self._robot = self.system._setup(self._client)

    def _observe(self) -> tuple[np.ndarray, dict[str, Any]]:
        y, com, tipped = self.system._observe(self._client, self._robot, self._masses)
        return y, {"com": com, "tipped": tipped, "step": self._k}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        """Drop the robot, run the seeded random burn-in, and observe.

        The burn-in controls are ``numpy.random.default_rng(seed).uniform(-1, 1, (n, 12))``,
        those of ``Quadruped.simulate(controls, seed=seed)``; with ``seed=None`` they continue
        the env's random stream (a new start each episode).

        ``options["burn_in"]`` sets the number of random steps (default ``Quadruped.burn_in``);
        ``options["history"] = T`` (at most the burn-in) adds to ``info`` the history a
        controller's first call needs: ``"y_hist"`` (T + 1, 35), the last T + 1 observations
        (the one returned last), and ``"u_hist"`` (T, 12), the burn-in's last T controls.

        Raises:
            ValueError: options that are not non-negative integers, or history > burn_in.
        """
        super().reset(seed=seed)
        options = options or {}
        burn = _steps('options["burn_in"]', options.get("burn_in", self.system.burn_in))
        history = _steps('options["history"]', options.get("history", 0))
        if history > burn:
            raise ValueError(f'options["history"] ({history}) cannot exceed the burn-in ({burn})')
        if self._client is None:
            self._client, self._robot, self._masses = self.system.connect()
        else:
            self._rebuild()
        controls, ys = self.np_random.uniform(-1, 1, (burn, self.system.n_u)), []
        for i, control in enumerate(controls):
            if i >= burn - history:  # reading the state leaves the simulation as it is
                ys.append(self._observe()[0])
            self.system._step(self._client, self._robot, control)
        self._k = 0
        y, info = self._observe()
        if history:
            info["y_hist"] = np.stack([*ys, y])
            info["u_hist"] = controls[burn - history:].astype(np.float32)
        return y, info

    def step(self, action) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Hold 12 controls for ``dt``: the 5-tuple (obs, reward, terminated, truncated, info).

        Raises:
            ValueError: an action of the wrong size, NaN / inf, or outside [-1, 1].
            RuntimeError: ``step`` before ``reset``.
        """
        if self._client is None:
            raise RuntimeError("call reset() before step()")
        u = _vector("action", action, self.system.n_u)
        check_bounds("action", u, -1.0, 1.0,
                     context=" (the quadruped's controls are scaled to [-1, 1])")
        self.system._step(self._client, self._robot, u.astype(np.float32).astype(np.float64))
        self._k += 1
        y, info = self._observe()
        truncated = self.max_steps is not None and self._k >= self.max_steps
        reward = -((info["com"] - self.target_height) ** 2)
        return y, float(reward), info["tipped"], bool(truncated), info

    def render(self) -> np.ndarray | None:
        """An (H, W, 3) uint8 image from a camera following the robot ("rgb_array"), or None."""
        if self.render_mode is None:
            return None
        if self._client is None:
            raise RuntimeError("call reset() before render()")
        return _render(self._client, self._robot, self.frame_size).copy()

    def close(self) -> None:
        """Disconnect the PyBullet client (safe to call more than once)."""
        if self._client is not None:
            self._client.disconnect()
            self._client = self._robot = self._masses = None


def _register() -> None:
    for env_id, entry_point in ((_DOUBLE_WELL_ID, "ekm_lite.envs:DoubleWellEnv"),
                                (_QUADRUPED_ID, "ekm_lite.envs:QuadrupedEnv")):
        if env_id not in gymnasium.registry:  # a reload must not warn about overriding
            gymnasium.register(env_id, entry_point=entry_point)


_register()
