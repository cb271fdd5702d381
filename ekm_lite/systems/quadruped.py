"""The paper's quadruped: PyBullet's Vision 60 with a widened base, 12 actuators, 0.075 s steps.

Spanbauer & Hunter, "Extended Koopman Models", section "Quadrupedal robot": the Vision 60
model, modified to widen the base so that uniformly random controls never leave it on its
back; a rotary actuator under velocity control at each hip and knee, one under position
control for the abduction of each leg; timesteps of 0.075 s simulated more finely.

The URDF comes from ``pybullet_data`` (shipped with the pybullet wheel) and is edited at run
time: each edit must match the stock file exactly once, and the result is written to the
cache directory. PyBullet is imported lazily, so ``import ekm_lite`` does not print its banner.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import hashlib
import io
import multiprocessing
import os
import sys
import tempfile
import warnings
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ekm_lite._checks import as_float_array, check_bounds
from ekm_lite.data import (
    TrajectorySet,
    Windows,
    atomic_write,
    cache_dir,
    cache_key,
    cached,
    make_windows,
    readable_npz,
)

ABDUCTION_JOINTS = (0, 4, 8, 12)  # position control within the URDF limits (+-0.43 rad)
HIP_KNEE_JOINTS = (1, 2, 5, 6, 9, 10, 13, 14)  # velocity control
ACTUATED = tuple(sorted(ABDUCTION_JOINTS + HIP_KNEE_JOINTS))  # the order of the 12 controls
_ABD = [ACTUATED.index(j) for j in ABDUCTION_JOINTS]  # their columns in a control vector
_HIP_KNEE = [ACTUATED.index(j) for j in HIP_KNEE_JOINTS]
OBSERVATIONS = (
    ("com_height",) + ("base_height",) + tuple(f"up_{a}" for a in "xyz")
    + tuple(f"vel_{a}" for a in "xyz") + tuple(f"omega_{a}" for a in "xyz")
    + tuple(f"q{j}" for j in ACTUATED) + tuple(f"dq{j}" for j in ACTUATED))

# The left-right mirror (body y -> -y). The legs are 0-2 front left, 4-6 back left, 8-10 front
# right, 12-14 back right, with the same joint axes on both sides: an abduction angle (about x)
# changes sign under the mirror, a hip or knee angle (about y) does not.
_MIRROR_U = np.array([6, 7, 8, 9, 10, 11, 0, 1, 2, 3, 4, 5])  # control k <- control _MIRROR_U[k]
_MIRROR_U_SIGN = np.array([-1.0, 1.0, 1.0] * 4)
_MIRROR_Y = np.concatenate([np.arange(11), 11 + _MIRROR_U, 23 + _MIRROR_U])
_MIRROR_Y_SIGN = np.concatenate([[1.0, 1.0],  # COM and base height
                                 [1.0, -1.0, 1.0],  # up axis: a vector
                                 [1.0, -1.0, 1.0],  # linear velocity: a vector
                                 [-1.0, 1.0, -1.0],  # angular velocity: a pseudovector
                                 _MIRROR_U_SIGN, _MIRROR_U_SIGN])  # joint angles and speeds


@contextlib.contextmanager
def _silent_stdout():
    """Silence what PyBullet prints while it loads and connects (``argv[0]=`` and the like).

    Its "pybullet build time" banner sits in a buffer of its own and still appears when the
    process exits; only simulating a quadruped triggers it, never ``import ekm_lite``.
    """
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
        with contextlib.redirect_stdout(io.StringIO()):  # what it writes through Python
            yield
    finally:
        ctypes.CDLL(None).fflush(None)  # C's stdout buffer, before the descriptor returns
        os.dup2(saved, 1)
        os.close(saved)


@functools.cache
def _pybullet():
    """PyBullet and its data path, imported once, on first use (it prints a banner)."""
    try:
        with _silent_stdout():
            import pybullet
            import pybullet_data
            from pybullet_utils import bullet_client
    except ImportError as err:  # pragma: no cover - depends on the environment
        raise ImportError("the quadruped needs pybullet: pip install 'ekm_lite[sim]'") from err
    return pybullet, pybullet_data, bullet_client


@dataclass
class Trajectory:
    """One simulated run: ``n_steps`` controls and the n_steps + 1 states around them.

    Attributes:
        y: (n_steps + 1, n_y) observations, float32 (names in ``Quadruped.observation_names``).
        u: (n_steps, 12) controls in [-1, 1], the units the models take.
        com: (n_steps + 1,) whole-body center-of-mass height in meters.
        tipped: (n_steps + 1,) True where the body is upside down (its up axis below the
            horizon).
        frames: rendered images (H, W, 3) uint8 when ``simulate(..., frames=k)`` asked for
            them, else None.
    """

    y: np.ndarray
    u: np.ndarray
    com: np.ndarray
    tipped: np.ndarray
    frames: list[np.ndarray] | None = None


@dataclass(frozen=True)
class SavedWindows(Windows):
    """Held-out windows with the simulator's state saved at each window's last observation.

    Made by :meth:`~ekm_lite.systems.Quadruped.ceiling_windows`; the perturbation oracle
    (:class:`ekm_lite.baselines.OracleQuadruped`) restarts the simulator from these states.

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

@dataclass(frozen=True)
class Quadruped:
    """Vision 60 in PyBullet (DIRECT mode, a plane, gravity) with a widened base.

    Controls are 12 numbers in [-1, 1], held for one step of ``dt`` seconds: for the abduction
    joints a position target of ``u * 0.43`` rad (the URDF's limits), for the hips and knees a
    velocity target of ``u * joint_speed`` rad/s; motors use the URDF's effort limits.

    Attributes:
        dt: one timestep (the paper: 0.075 s).
        substeps: physics steps per timestep (PyBullet's own default is 240 Hz, i.e. 18).
        body_size: the widened body box (visual and collision), meters. The stock collision
            box is 0.05 x 0.25 x 0.19 m; see ``benchmarks/quadruped_data.py`` for the tip-over
            counts that chose 2 x 2. None: the stock file (for comparison).
        joint_speed: velocity target of a hip or knee at ``|u| = 1`` (the URDF allows 30 rad/s,
            which makes the robot jump). 4 rad/s is the fastest speed at which the simulator's
            own ceiling (``benchmarks/quadruped_ceiling.py``: the true simulator restarted with
            its joints off by 1e-4 or 1e-2 rad) keeps a median of 120 steps within 2 cm on
            the 400 held-out windows; at 10 rad/s it is 46 steps at best (100 windows).
        burn_in: random-control steps after the reset before a trajectory starts.
        deterministic_pairs: let PyBullet sort its overlapping pairs each step
            (``deterministicOverlappingPairs``). Only then does a state restored from a
            ``.bullet`` file continue bit for bit (:meth:`ceiling_windows` needs it); off by
            default because the shipped data and models were simulated without it.

    Example:
        >>> sim = Quadruped()
        >>> traj = sim.random_trajectory(5, seed=0)
        >>> traj.y.shape, traj.u.shape, traj.com.shape
        ((6, 35), (5, 12), (6,))
    """

    dt: float = 0.075
    substeps: int = 18
    body_size: tuple[float, float, float] | None = (2.0, 2.0, 0.19)
    joint_speed: float = 4.0
    burn_in: int = 50
    deterministic_pairs: bool = False

    n_u = 12
    observation_names = OBSERVATIONS

    @property
    def n_y(self) -> int:
        return len(OBSERVATIONS)

    @property
    def u_max(self) -> float:
        return 1.0

    def params(self) -> dict:
        """Everything that shapes a trajectory (cache keys, cards)."""
        values = asdict(self)
        if not self.deterministic_pairs:  # keeps the cache keys of data made before the field
            del values["deterministic_pairs"]
        return {"system": "quadruped", **values, "version": 2}  # 2: the head is all of y

    @classmethod
    def from_params(cls, params: dict) -> Quadruped:
        """The simulator that :meth:`params` (or a card's ``data``) describes.

        Keys that are not fields (the dataset's sizes, the version) are ignored; a list
        ``body_size`` (as JSON stores it) becomes a tuple.

        Raises:
            ValueError: ``params`` are not of a quadruped.

        Example:
            >>> Quadruped.from_params(Quadruped(joint_speed=2.5).params()).joint_speed
            2.5
        """
        if params.get("system") != "quadruped":
            raise ValueError(f"not the parameters of a quadruped: {params.get('system')!r}")
        names = {f.name for f in fields(cls)}
        kw = {k: v for k, v in params.items() if k in names}
        if kw.get("body_size") is not None:
            kw["body_size"] = tuple(kw["body_size"])
        return cls(**kw)

    # ------------------------------------------------------------------ the robot
    def urdf(self) -> Path:
        """The edited Vision 60 URDF (written once to the cache directory)."""
        _, pybullet_data, _ = _pybullet()
        stock = (Path(pybullet_data.getDataPath()) / "quadruped" / "vision60.urdf").read_text()
        text = stock if self.body_size is None else edit_urdf(stock, self.body_size)
        digest = hashlib.sha256(text.encode()).hexdigest()[:16]
        path = cache_dir() / f"vision60-{digest}.urdf"
        if not path.exists():
            atomic_write(path, lambda tmp: Path(tmp).write_text(text))
        return path

    def connect(self):
        """A fresh PyBullet simulation of the robot, standing on the plane, to look at directly.

        It is the simulation every trajectory runs in: gravity on, a physics step of
        ``dt / substeps``, the robot of :meth:`urdf` loaded with the file's inertia at 0.45 m,
        hips and knees bent to stand. Query it with PyBullet's own calls (``getJointInfo``,
        ``getDynamicsInfo``, ...), and disconnect the client when done.

        Returns:
            ``(client, robot, masses)``: the ``BulletClient``, the robot's body id and the
            masses in kg of its base (first) and its 16 links.

        Example:
            >>> client, robot, masses = Quadruped().connect()
            >>> masses.shape, client.getNumJoints(robot)
            ((17,), 16)
            >>> client.disconnect()
        """
        pybullet, pybullet_data, bullet_client = _pybullet()
        with _silent_stdout():
            client = bullet_client.BulletClient(connection_mode=pybullet.DIRECT)
        if self.deterministic_pairs:
            client.setPhysicsEngineParameter(deterministicOverlappingPairs=1)
        client.setAdditionalSearchPath(pybullet_data.getDataPath())
        client.setGravity(0, 0, -9.81)
        client.setTimeStep(self.dt / self.substeps)
        client.loadURDF("plane.urdf")
        robot = client.loadURDF(str(self.urdf()), [0, 0, 0.45],
                                flags=pybullet.URDF_USE_INERTIA_FROM_FILE)
        for j in HIP_KNEE_JOINTS:  # start standing: hips and knees bent
            client.resetJointState(robot, j, 0.8 if j % 4 == 1 else 1.6)
        masses = np.array([client.getDynamicsInfo(robot, k)[0]
                           for k in range(-1, client.getNumJoints(robot))])
        return client, robot, masses

    def _step(self, client, robot, u: np.ndarray) -> None:
        """Set the 12 motor targets from one control and simulate one step of ``dt``."""
        pybullet, _, _ = _pybullet()
        angles, speeds = 0.43 * u[_ABD], self.joint_speed * u[_HIP_KNEE]
        client.setJointMotorControlArray(robot, ABDUCTION_JOINTS, pybullet.POSITION_CONTROL,
                                         targetPositions=angles.tolist(), forces=[375.0] * 4)
        client.setJointMotorControlArray(robot, HIP_KNEE_JOINTS, pybullet.VELOCITY_CONTROL,
                                         targetVelocities=speeds.tolist(), forces=[87.5] * 8)
        for _ in range(self.substeps):
            client.stepSimulation()

    def _observe(self, client, robot, masses: np.ndarray) -> tuple[np.ndarray, float, bool]:
        pos, quat = client.getBasePositionAndOrientation(robot)
        rot = np.array(client.getMatrixFromQuaternion(quat)).reshape(3, 3)  # body -> world
        lin, ang = client.getBaseVelocity(robot)
        links = client.getLinkStates(robot, list(range(len(masses) - 1)))  # masses: base+links
        heights = np.array([pos[2]] + [s[0][2] for s in links])  # link COMs (base: origin)
        com = float(masses @ heights / masses.sum())
        joints = client.getJointStates(robot, ACTUATED)
        up = rot[2]  # the world's up axis in body coordinates (roll and pitch, no yaw)
        y = np.concatenate([[com, pos[2]], up, rot.T @ lin, rot.T @ ang,
                            [s[0] for s in joints], [s[1] for s in joints]])
        return y.astype(np.float32), com, bool(rot[2, 2] < 0)

    # ------------------------------------------------------------------ public API
    def simulate(self, controls, seed: int = 0, burn_in: int | None = None,
                 frames: int = 0, frame_size: tuple[int, int] = (320, 240)) -> Trajectory:
        """Run chosen controls (n_steps, 12) in [-1, 1] after a seeded random burn-in.

        Args:
            controls: (n_steps, 12) controls held for ``dt`` each.
            seed: seeds the burn-in controls (the state the run starts from).
            burn_in: random steps before the run (default ``self.burn_in``).
            frames: if > 0, also render every ``frames``-th state with TinyRenderer; the
                images are returned in ``Trajectory.frames``.

        Raises:
            ValueError: wrong shape, NaN / inf, or a control outside [-1, 1].
        """
        u = as_float_array("controls", controls, 2, self.n_u)
        check_bounds("controls", u, -1.0, 1.0,
                     context=" (the quadruped's controls are scaled to [-1, 1])")
        rng = np.random.default_rng(seed)
        burn = self.burn_in if burn_in is None else burn_in
        return self._run(rng.uniform(-1, 1, (burn, self.n_u)), u, frames, frame_size)

    def random_trajectory(self, n_steps: int, seed: int = 0) -> Trajectory:
        """Uniformly random controls in [-1, 1], each held for one 0.075 s step."""
        rng = np.random.default_rng(seed)
        burn = rng.uniform(-1, 1, (self.burn_in, self.n_u))
        return self._run(burn, rng.uniform(-1, 1, (n_steps, self.n_u)))

    def simulate_from(self, state: bytes, controls, joint_offsets=None) -> Trajectory:
        """Run controls (n_steps, 12) from a saved state, its 12 joint angles shifted.

        PyBullet restores the state from a ``.bullet`` file (``saveBullet`` and
        ``restoreState(fileName=...)``, through a temporary file) into a fresh client of this
        simulator (an in-memory ``saveState`` lives only as long as its client). With no
        offsets and ``deterministic_pairs`` on, every observation after the first is bit for
        bit the run that saved the state; with it off, they can part from the first step.

        Args:
            state: the bytes of a ``.bullet`` file saved by this simulator, for example
                ``ceiling_windows(...).states[i]``.
            controls: (n_steps, 12) controls in [-1, 1], held for ``dt`` each.
            joint_offsets: (12,) radians added to the actuated joint angles once, before the
                first observation (in the order of ``ACTUATED``; velocities kept); or
                (n_steps, 12), a state error made at every step: row 0 as a (12,) offset,
                row k > 0 added after observation k, before step k (so that each
                observation shows the error carried from earlier steps); or None.

        Returns:
            A :class:`Trajectory` of n_steps + 1 states, the restored one first. Its first
            COM height is of the restored links; after a step, PyBullet reports the links where
            its last physics substep found them (1/240 s earlier), as in every straight run.

        Raises:
            ValueError: bad controls or offsets, or bytes PyBullet cannot restore.
        """
        u = as_float_array("controls", controls, 2, self.n_u)
        check_bounds("controls", u, -1.0, 1.0,
                     context=" (the quadruped's controls are scaled to [-1, 1])")
        if not isinstance(state, bytes) or not state:
            raise ValueError(f"state must be the bytes of a .bullet file, got {type(state)}")
        offsets = None
        if joint_offsets is not None:
            offsets = np.asarray(joint_offsets)
            if offsets.ndim == 1:
                offsets = as_float_array("joint_offsets", offsets, 1, self.n_u)[None]  # (1, 12)
            else:
                offsets = as_float_array("joint_offsets", offsets, 2, self.n_u)  # (n_steps, 12)
                if len(offsets) != len(u):
                    raise ValueError(f"joint_offsets of shape (n_steps, 12) need one row per "
                                     f"control: {len(offsets)} rows for {len(u)} controls")
        return self._session(u, state=state, offsets=offsets)[0]

    def simulate_from_observation(self, observation, controls) -> Trajectory:
        """Run controls (n_steps, 12) from the state that one observation (35 numbers) describes.

        The robot is placed at x = y = 0 with yaw 0 (the plane makes both symmetries), its
        base at ``base_height`` tilted by the up axis, the body-frame velocities turned into
        the world's, and the 12 actuated joints at their angles and speeds. What PyBullet keeps
        beside these (its contact points, the solver's warm start) starts afresh. Comparing the
        run with the one that made the observation measures how much of the state the 35
        numbers hold (``benchmarks/quadruped_markov.py``).

        Args:
            observation: (35,) one observation, in the order of ``OBSERVATIONS``.
            controls: (n_steps, 12) controls in [-1, 1], held for ``dt`` each.

        Returns:
            A :class:`Trajectory` of n_steps + 1 states, the rebuilt one first.

        Raises:
            ValueError: wrong shape, NaN / inf, a control outside [-1, 1], or an up axis that
                is not of unit length (within 1e-3).

        Example:
            >>> sim = Quadruped()
            >>> run = sim.random_trajectory(3, seed=0)
            >>> again = sim.simulate_from_observation(run.y[0], run.u)
            >>> again.y.shape
            (4, 35)
        """
        y = as_float_array("observation", observation, 1, self.n_y)
        u = as_float_array("controls", controls, 2, self.n_u)
        check_bounds("controls", u, -1.0, 1.0,
                     context=" (the quadruped's controls are scaled to [-1, 1])")
        up = y[2:5].astype(np.float64)
        if abs(np.linalg.norm(up) - 1.0) > 1e-3:
            raise ValueError(f"the observation's up axis (up_x, up_y, up_z) must have unit "
                             f"length, got {np.linalg.norm(up):.4f}")
        return self._session(u, start=y)[0]

    def dataset(self, n_steps: int = 500_000, n_chains: int = 50, seed: int = 0,
                workers: int = 2, cache: bool = True, progress: bool = True) -> TrajectorySet:
        """The training data: ``n_steps`` steps of uniformly random controls.

        Simulated as ``n_chains`` independent runs of ``n_steps // n_chains`` steps by
        ``workers`` processes (one PyBullet client each). Every chain is one chunk, written
        atomically to the cache as it finishes, so an interrupted generation resumes with the
        chunks it lacks. Chain k draws its controls from the k-th child of
        ``numpy.random.SeedSequence(seed)`` spawned for this dataset, a stream no
        ``random_trajectory(n, seed=...)`` call reproduces.

        Returns:
            A :class:`~ekm_lite.data.TrajectorySet`: ``y`` (C, L+1, n_y) float32, ``u``
            (C, L, 12) float32, ``head`` (C, L+1, 35) = the observations themselves (names
            ``OBSERVATIONS``; the COM height first, in meters), so a model can supervise
            any of them.
        """
        if n_steps <= 0 or n_chains <= 0 or n_steps % n_chains:
            raise ValueError(f"n_steps ({n_steps}) must be a positive multiple of n_chains "
                             f"({n_chains})")
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        params = {**self.params(), "n_steps": n_steps, "n_chains": n_chains, "seed": seed}
        length = n_steps // n_chains
        folder = cache_dir() / f"quadruped-chunks-{cache_key(params)}"

        def make() -> TrajectorySet:
            seeds = np.random.SeedSequence(seed).spawn(n_chains)
            paths = [folder / f"chain-{k:04d}.npz" for k in range(n_chains)]
            keys = ("y", "u", "com", "tipped")
            todo = [k for k in range(n_chains) if readable_npz(paths[k], keys) is None]
            bar = tqdm(total=n_chains, initial=n_chains - len(todo), disable=not progress,
                       desc="quadruped data", unit="chain")
            context = multiprocessing.get_context("spawn")  # fresh interpreters, no torch fork
            with ProcessPoolExecutor(min(workers, max(1, len(todo))), mp_context=context) as pool:
                jobs = [pool.submit(_write_chain, self, seeds[k], length, paths[k])
                        for k in todo]
                for job in as_completed(jobs):
                    job.result()
                    bar.update()
            bar.close()
            chains = []  # the chunks stay in the cache folder; the assembled file is cached too
            for path in paths:
                chain = readable_npz(path, keys)
                if chain is None:
                    raise RuntimeError(f"chunk {path} could not be read after it was written")
                chains.append(tuple(chain[k] for k in keys))
            y, u, _, tipped = (np.stack(a) for a in zip(*chains, strict=True))
            if tipped.any():  # the widened base exists to prevent this
                warnings.warn(f"{int(tipped.sum())} of {tipped.size} states in the quadruped "
                              "data are upside down", RuntimeWarning, stacklevel=3)
            return TrajectorySet(y, u, y, OBSERVATIONS, params)  # y[..., 0] is the COM height

        data = cached(params, make) if cache else make()
        # the control box, for the models (not part of the cache key: the data do not depend on it)
        return TrajectorySet(data.y, data.u, data.head, data.head_names,
                             {**data.params, "u_max": self.u_max})

    def dataset_chain(self, index: int, n_steps: int = 500_000, n_chains: int = 50,
                      seed: int = 0) -> Trajectory:
        """Chain ``index`` of ``dataset(n_steps, n_chains, seed)``, simulated alone.

        The same numbers as that chain of the dataset, without simulating the others (a
        regression test recomputes a few held-out windows this way).
        """
        if not 0 <= index < n_chains:
            raise ValueError(f"index must be in [0, {n_chains}), got {index}")
        return _chain(self, np.random.SeedSequence(seed).spawn(n_chains)[index],
                      n_steps // n_chains)

    def ceiling_windows(self, n_windows: int = 20, horizon: int = 120, max_history: int = 8,
                        seed: int = 1) -> SavedWindows:
        """Held-out windows that carry the simulator state at each window's last observation.

        Laid out as :func:`ekm_lite.evaluate.quadruped_windows` lays out its windows (the
        first ``n_windows`` when that is not a multiple of 20): chain k of 20 windows is the
        k-th chain of this simulator's ``dataset(..., seed=seed)``, simulated again here, in
        this process, saving the state after observing y_T of each window. The simulator must
        sort its overlapping pairs, so the windows are not those of ``Quadruped()`` itself.
        Cost: ``n_windows * (max_history + horizon + 1)`` steps plus one burn-in per chain
        (about 400 steps/s on one core).

        Raises:
            ValueError: n_windows < 1, horizon < 1, max_history < 0, seed 0 (the training
                data's seed), or ``deterministic_pairs`` off (the states would not restore
                bit for bit).

        Example:
            >>> sim = Quadruped(deterministic_pairs=True)
            >>> windows = sim.ceiling_windows(n_windows=2, horizon=3, max_history=1)
            >>> windows.y_hist.shape, windows.head.shape, len(windows.states)
            ((2, 2, 35), (2, 3, 1), 2)
        """
        from ekm_lite.evaluate import WINDOWS_PER_CHAIN

        if n_windows < 1 or horizon < 1 or max_history < 0:
            raise ValueError(f"need n_windows >= 1, horizon >= 1 and max_history >= 0, got "
                             f"{n_windows}, {horizon}, {max_history}")
        if seed == 0:
            raise ValueError("seed 0 generates the training data; held-out windows need "
                             "another seed")
        if not self.deterministic_pairs:
            raise ValueError("saved states continue bit for bit only when PyBullet sorts its "
                             "overlapping pairs: use Quadruped(deterministic_pairs=True, ...)")
        span = max_history + horizon + 1  # observations a window holds; also the stride
        n_chains = -(-n_windows // WINDOWS_PER_CHAIN)
        parts = []
        for k, child in enumerate(np.random.SeedSequence(seed).spawn(n_chains)):
            count = min(WINDOWS_PER_CHAIN, n_windows - k * WINDOWS_PER_CHAIN)
            rng = np.random.default_rng(child)  # the draws of _chain, cut to `count` windows
            burn = rng.uniform(-1, 1, (self.burn_in, self.n_u))
            u = rng.uniform(-1, 1, (WINDOWS_PER_CHAIN * span, self.n_u))[: count * span]
            saves = [i * span + max_history for i in range(count)]
            traj, states = self._session(u, burn=burn, save_at=saves)
            data = TrajectorySet(traj.y[None], traj.u[None],
                                 traj.com[None, :, None].astype(np.float32), ("com_height",))
            w = make_windows(data, max_history, horizon)
            tipped = traj.tipped[np.arange(count)[:, None] * span + np.arange(span)]  # (W, span)
            parts.append((w, states, tipped))
        return SavedWindows(
            y_hist=np.concatenate([w.y_hist for w, _, _ in parts]),
            u_hist=np.concatenate([w.u_hist for w, _, _ in parts]),
            u_future=np.concatenate([w.u_future for w, _, _ in parts]),
            head=np.concatenate([w.head for w, _, _ in parts]),
            states=tuple(s for _, states, _ in parts for s in states),
            tipped=np.concatenate([t for _, _, t in parts]),
            system=self)

    def _run(self, burn: np.ndarray, u: np.ndarray, frames: int = 0,
             frame_size: tuple[int, int] = (320, 240)) -> Trajectory:
        return self._session(u, burn=burn, frames=frames, frame_size=frame_size)[0]

    def _session(self, u: np.ndarray, burn: np.ndarray | None = None, state: bytes | None = None,
                 offsets: np.ndarray | None = None, save_at: Sequence[int] = (), frames: int = 0,
                 frame_size: tuple[int, int] = (320, 240), start: np.ndarray | None = None
                 ) -> tuple[Trajectory, list[bytes]]:
        """One client: run ``burn`` (or restore ``state``, or place the robot as the observation
        ``start`` says), then observe and step each control, adding row k of ``offsets``
        (K, 12) to the joint angles before each step k < K (row 0 before the first observation,
        later rows after observation k); the state is saved (``.bullet`` bytes) after observing
        each step in ``save_at``."""
        u, saves = u.astype(np.float32), set(save_at)  # stored controls = the applied ones
        client, robot, masses = self.connect()
        try:
            with tempfile.TemporaryDirectory(prefix="ekm-lite-bullet-") as tmp:
                path = str(Path(tmp) / "state.bullet")
                if state is not None:
                    Path(path).write_bytes(state)
                    _restore(client, path)
                if start is not None:
                    _place(client, robot, start)
                for control in [] if burn is None else burn:
                    self._step(client, robot, control)
                n_offsets = 0 if offsets is None else len(offsets)
                if n_offsets:
                    _shift_joints(client, robot, offsets[0])
                ys, coms, tips, images, states = [], [], [], [], []
                for k in range(len(u) + 1):
                    y, com, tip = self._observe(client, robot, masses)
                    ys.append(y)
                    coms.append(com)
                    tips.append(tip)
                    if frames and k % frames == 0:
                        images.append(_render(client, robot, frame_size))
                    if k in saves:
                        client.saveBullet(path)
                        states.append(Path(path).read_bytes())
                    if k == len(u):
                        break
                    if 0 < k < n_offsets and offsets[k].any():
                        _shift_joints(client, robot, offsets[k])  # observation k: carried error
                    self._step(client, robot, u[k].astype(np.float64))
        finally:
            client.disconnect()
        return Trajectory(np.stack(ys), u, np.array(coms), np.array(tips),
                          images if frames else None), states


def mirror(y: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The left-right mirror image of observations (..., 35) and controls (..., 12).

    The widened robot is symmetric about its sagittal plane (body y -> -y): its left and right
    legs swap, each abduction angle, speed and control changes sign, the hips and knees keep
    theirs, and so do the heights; the up axis and the linear velocity lose their y, the
    angular velocity its x and z. The mirror of a run is a run of the same physics (PyBullet
    agrees to micrometres of COM height one step ahead: ``tests/test_quadruped.py``).
    Mirroring twice gives the input back; the dtype is kept.

    Raises:
        ValueError: a last axis that is not 35 (observations) or 12 (controls).

    Example:
        >>> y, u = np.zeros((3, 35)), np.eye(12)[:2]
        >>> float(mirror(y, u)[1][0, 6]), float(mirror(*mirror(y, u))[1][0, 0])
        (-1.0, 1.0)
    """
    y, u = np.asarray(y), np.asarray(u)
    for name, array, size in (("observations", y, len(OBSERVATIONS)),
                              ("controls", u, len(ACTUATED))):
        if array.ndim < 1 or array.shape[-1] != size:
            raise ValueError(f"{name} must have last dimension {size}, got shape {array.shape}")
    return (y[..., _MIRROR_Y] * _MIRROR_Y_SIGN.astype(y.dtype),
            u[..., _MIRROR_U] * _MIRROR_U_SIGN.astype(u.dtype))


def mirrored_chains(data: TrajectorySet) -> TrajectorySet:
    """The chains of a quadruped dataset followed by their mirror images (twice the chains).

    A mirrored chain (:func:`mirror`) is a run the simulator could have made, so the data
    double at no simulation cost: the training lever ``ekm-lite train quadruped --mirror``.
    The head's columns must be observations, by name, whose mirror images are in the head too
    (all 35, or a left-right symmetric choice of them); ``params`` records ``"mirrored": True``.

    Raises:
        ValueError: a head column that is not an observation, or one whose mirror image is
            not in the head.
    """
    names = list(data.head_names)
    unknown = [n for n in names if n not in OBSERVATIONS]
    if unknown:
        raise ValueError(f"cannot mirror head columns that are not observations: {unknown}")
    source = [OBSERVATIONS[_MIRROR_Y[OBSERVATIONS.index(n)]] for n in names]
    lacking = sorted({s for s in source if s not in names})
    if lacking:
        raise ValueError(f"the head lacks the mirror images {lacking} of its columns")
    sign = np.array([_MIRROR_Y_SIGN[OBSERVATIONS.index(n)] for n in names], data.head.dtype)
    head = data.head[..., [names.index(s) for s in source]] * sign
    y, u = mirror(data.y, data.u)
    return TrajectorySet(np.concatenate([data.y, y]), np.concatenate([data.u, u]),
                         np.concatenate([data.head, head]), data.head_names,
                         {**data.params, "mirrored": True})


def upright_chains(data: TrajectorySet) -> TrajectorySet:
    """The chains of a quadruped dataset in which the body never turns past vertical.

    A run that tips the widened body onto its edge or its back (its up axis at or below the
    horizon, observation ``up_z`` <= 0) is left out whole, so that every training window is of
    a robot on its feet or its belly. The dropped chains are listed in ``params``.
    """
    up_z = data.y[..., OBSERVATIONS.index("up_z")]  # (C, L+1)
    keep = (up_z > 0).all(axis=1)
    dropped = [int(k) for k in np.flatnonzero(~keep)]
    params = {**data.params, "dropped_chains": dropped}
    return TrajectorySet(data.y[keep], data.u[keep], data.head[keep], data.head_names, params)


def _chain(sim: Quadruped, seed: np.random.SeedSequence, length: int) -> Trajectory:
    rng = np.random.default_rng(seed)
    return sim._run(rng.uniform(-1, 1, (sim.burn_in, sim.n_u)),
                    rng.uniform(-1, 1, (length, sim.n_u)))



def _place(client, robot, y: np.ndarray) -> None:
    """Put the robot in the state observation ``y`` describes (x = y = 0, yaw 0)."""
    y = y.astype(np.float64)
    up_x, up_y, up_z = y[2:5]
    roll, pitch = np.arctan2(up_y, up_z), -np.arcsin(np.clip(up_x, -1.0, 1.0))
    quat = client.getQuaternionFromEuler([roll, pitch, 0.0])
    rot = np.array(client.getMatrixFromQuaternion(quat)).reshape(3, 3)  # body -> world
    client.resetBasePositionAndOrientation(robot, [0.0, 0.0, y[1]], quat)
    client.resetBaseVelocity(robot, (rot @ y[5:8]).tolist(), (rot @ y[8:11]).tolist())
    for j, q, dq in zip(ACTUATED, y[11:23], y[23:35], strict=True):
        client.resetJointState(robot, j, q, dq)


def _shift_joints(client, robot, offsets: np.ndarray) -> None:
    """Add ``offsets`` (12,) to the actuated joint angles, keeping their speeds."""
    for j, offset in zip(ACTUATED, offsets, strict=True):
        q, dq = client.getJointState(robot, j)[:2]
        client.resetJointState(robot, j, q + offset, dq)


def _restore(client, path: str) -> None:
    """Restore a ``.bullet`` file into ``client``, or raise a ValueError."""
    pybullet, _, _ = _pybullet()
    try:
        with _silent_stdout():
            client.restoreState(fileName=path)
    except pybullet.error as err:
        raise ValueError("PyBullet could not restore the saved state (not a .bullet file of "
                         "this simulator?)") from err

def _write_chain(sim: Quadruped, seed: np.random.SeedSequence, length: int, path: Path) -> None:
    """One chain of the dataset, written atomically (runs in a worker process)."""
    traj = _chain(sim, seed, length)

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, y=traj.y, u=traj.u, com=traj.com.astype(np.float32),
                                tipped=traj.tipped)

    atomic_write(path, write)


def edit_urdf(stock: str, body_size: tuple[float, float, float], mass: float = 12.0) -> str:
    """Widen the Vision 60 body: visual and collision box ``body_size``, inertia of that box.

    Each edit must match the stock file exactly once (a changed pybullet_data fails loudly).
    """
    a, b, c = body_size
    i_xx, i_yy, i_zz = (mass / 12 * (b * b + c * c), mass / 12 * (a * a + c * c),
                        mass / 12 * (a * a + b * b))
    edits = [
        ('<box size="0.88 0.25 0.19"/>', f'<box size="{a} {b} {c}"/>'),  # visual
        ('<box size="0.05 0.25 0.19"/>', f'<box size="{a} {b} {c}"/>'),  # collision
        ('<inertia ixx="0.0986" ixy="0" ixz="0" iyy="0.8105" iyz="0" izz="0.8369"/>',
         f'<inertia ixx="{i_xx:.6g}" ixy="0" ixz="0" iyy="{i_yy:.6g}" iyz="0" '
         f'izz="{i_zz:.6g}"/>'),
        ('<mass value="12"/>', f'<mass value="{mass:g}"/>'),
    ]
    for old, new in edits:
        count = stock.count(old)
        if count != 1:
            raise RuntimeError(f"expected {old!r} once in vision60.urdf, found it {count} times")
        stock = stock.replace(old, new)
    return stock


def _render(client, robot, size: tuple[int, int]) -> np.ndarray:
    """A TinyRenderer image (H, W, 3) uint8 of the robot from a camera following it."""
    pybullet, _, _ = _pybullet()
    pos, _ = client.getBasePositionAndOrientation(robot)
    view = client.computeViewMatrixFromYawPitchRoll(pos, 2.2, 45, -25, 0, 2)
    proj = client.computeProjectionMatrixFOV(50, size[0] / size[1], 0.05, 20)
    _, _, rgba, _, _ = client.getCameraImage(size[0], size[1], view, proj,
                                             renderer=pybullet.ER_TINY_RENDERER)
    return np.asarray(rgba, dtype=np.uint8).reshape(size[1], size[0], 4)[..., :3]
