"""The paper's quadruped: PyBullet's Vision 60 with a widened base, 12 actuators, 0.075 s steps.

Spanbauer & Hunter, "Extended Koopman Models", section "Quadrupedal robot": the Vision 60
model, modified to widen the base so that uniformly random controls never leave it on its
back; a rotary actuator under velocity control at each hip and knee, one under position
control for the abduction of each leg; timesteps of 0.075 s simulated more finely.

The URDF comes from ``pybullet_data`` and is edited at run time (each edit must match the
stock file exactly once). PyBullet is imported lazily, so ``import ekm_lite`` prints no banner.
The training data are made in :mod:`.quadruped_data`, the restart from saved states (the
ceiling) in :mod:`ekm_lite.baselines.quadruped_oracle`.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import hashlib
import io
import os
import sys
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np

from ekm_lite._checks import as_float_array, check_bounds
from ekm_lite.data import TrajectorySet, _atomic_write, _cache_dir
from ekm_lite.systems import _vision60 as _v
from ekm_lite.systems import quadruped_data as _data

_POSIX = os.name == "posix"


def _flush_c_streams() -> None:
    """``fflush(NULL)`` in the C runtime: on POSIX the process's libc; on Windows the C runtime
    an extension module links is not the process's, so there is nothing reliable to flush."""
    if _POSIX:
        ctypes.CDLL(None).fflush(None)


@contextlib.contextmanager
def _silent_output(*fds: int):
    """Silence what PyBullet's C library writes to the descriptors ``fds`` (1: ``argv[0]=``
    and the like on connect; 2: its build banner on import) and what it prints through Python."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(fd) for fd in fds]
    try:
        with open(os.devnull, "w") as null:
            for fd in fds:
                os.dup2(null.fileno(), fd)
        with contextlib.redirect_stdout(io.StringIO()):  # what it writes through Python
            yield
    finally:
        _flush_c_streams()  # C's buffers, before the descriptors return
        for fd, copy in zip(fds, saved, strict=True):
            os.dup2(copy, fd)
            os.close(copy)


@functools.cache
def _pybullet():
    """PyBullet and its data path, imported once, on first use (it prints a banner)."""
    try:
        with _silent_output(1, 2):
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
class Quadruped:
    """Vision 60 in PyBullet (DIRECT mode, a plane, gravity) with a widened base.

    Controls are 12 numbers in [-1, 1], held for one step of ``dt`` seconds: for the abduction
    joints a position target of ``u * 0.43`` rad (the URDF's limits), for the hips and knees a
    velocity target of ``u * joint_speed`` rad/s; motors use the URDF's effort limits.

    Attributes:
        dt: one timestep (the paper: 0.075 s).
        substeps: physics steps per timestep (PyBullet's own default is 240 Hz, i.e. 18).
        body_size: the widened body box (visual and collision), meters (the stock collision
            box is 0.05 x 0.25 x 0.19 m). None: the stock file.
        joint_speed: velocity target of a hip or knee at ``|u| = 1``, rad/s (the URDF allows
            30, which makes the robot jump).
        burn_in: random-control steps after the reset before a trajectory starts.
        deterministic_pairs: let PyBullet sort its overlapping pairs each step
            (``deterministicOverlappingPairs``). Only then does a state restored from a
            ``.bullet`` file continue bit for bit (the ceiling's windows need it); off by
            default because the shipped data and models were simulated without it.

    The class attributes ``observation_names`` (the 35 observations, in order),
    ``actuated_joints`` (the PyBullet joint of each of the 12 controls, in order),
    ``abduction_joints`` (position control) and ``hip_knee_joints`` (velocity control) name
    the vectors the simulator takes and returns.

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
    observation_names = _v.OBSERVATIONS
    actuated_joints = _v.ACTUATED
    abduction_joints = _v.ABDUCTION_JOINTS
    hip_knee_joints = _v.HIP_KNEE_JOINTS

    @property
    def n_y(self) -> int:
        return len(_v.OBSERVATIONS)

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
        text = stock if self.body_size is None else _edit_urdf(stock, self.body_size)
        digest = hashlib.sha256(text.encode()).hexdigest()[:16]
        path = _cache_dir() / f"vision60-{digest}.urdf"
        if not path.exists():
            _atomic_write(path, lambda tmp: Path(tmp).write_text(text))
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
        pybullet, _, bullet_client = _pybullet()
        with _silent_output(1):
            client = bullet_client.BulletClient(connection_mode=pybullet.DIRECT)
        robot = self._setup(client)
        masses = np.array([client.getDynamicsInfo(robot, k)[0]
                           for k in range(-1, client.getNumJoints(robot))])
        return client, robot, masses

    def _setup(self, client) -> int:
        """Set up an empty client as every run starts (the plane, the robot standing); its id."""
        pybullet, pybullet_data, _ = _pybullet()
        if self.deterministic_pairs:
            client.setPhysicsEngineParameter(deterministicOverlappingPairs=1)
        client.setAdditionalSearchPath(pybullet_data.getDataPath())
        client.setGravity(0, 0, -9.81)
        client.setTimeStep(self.dt / self.substeps)
        client.loadURDF("plane.urdf")
        robot = client.loadURDF(str(self.urdf()), [0, 0, 0.45],
                                flags=pybullet.URDF_USE_INERTIA_FROM_FILE)
        for j in _v.HIP_KNEE_JOINTS:  # start standing: hips and knees bent
            client.resetJointState(robot, j, 0.8 if j % 4 == 1 else 1.6)
        return robot

    def _step(self, client, robot, u: np.ndarray) -> None:
        """Set the 12 motor targets from one control and simulate one step of ``dt``."""
        pybullet, _, _ = _pybullet()
        angles, speeds = 0.43 * u[_v.ABD], self.joint_speed * u[_v.HIP_KNEE]
        client.setJointMotorControlArray(robot, _v.ABDUCTION_JOINTS, pybullet.POSITION_CONTROL,
                                         targetPositions=angles.tolist(), forces=[375.0] * 4)
        client.setJointMotorControlArray(robot, _v.HIP_KNEE_JOINTS, pybullet.VELOCITY_CONTROL,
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
        joints = client.getJointStates(robot, _v.ACTUATED)
        up = rot[2]  # the world's up axis in body coordinates (roll and pitch, no yaw)
        y = np.concatenate([[com, pos[2]], up, rot.T @ lin, rot.T @ ang,
                            [s[0] for s in joints], [s[1] for s in joints]])
        return y.astype(np.float32), com, bool(rot[2, 2] < 0)

    # ------------------------------------------------------------------ running it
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
        return self._session(u, rng.uniform(-1, 1, (burn, self.n_u)), frames, frame_size)

    def random_trajectory(self, n_steps: int, seed: int | np.random.SeedSequence = 0
                          ) -> Trajectory:
        """Uniformly random controls in [-1, 1], each held for one 0.075 s step.

        ``seed`` seeds the burn-in's controls and then the run's (``_random_controls``);
        the training data's chains are these runs, seeded by children of a ``SeedSequence``.
        """
        burn, u = self._random_controls(n_steps, seed)
        return self._session(u, burn)

    def _random_controls(self, n_steps: int, seed) -> tuple[np.ndarray, np.ndarray]:
        """The random controls of a run: ``(burn_in, 12)`` for the burn-in, then ``(n_steps,
        12)``, in this order from ``numpy.random.default_rng(seed)``. A run's first k steps
        do not depend on how many follow: the one draw order of every random run."""
        rng = np.random.default_rng(seed)
        burn = rng.uniform(-1, 1, (self.burn_in, self.n_u))
        return burn, rng.uniform(-1, 1, (n_steps, self.n_u))

    def dataset(self, n_steps: int = 500_000, n_chains: int = 50, seed: int = 0,
                workers: int = 2, cache: bool = True, progress: bool = True) -> TrajectorySet:
        """The training data: ``n_steps`` steps of uniformly random controls.

        Simulated as ``n_chains`` independent runs of ``n_steps // n_chains`` steps by
        ``workers`` processes (one PyBullet client each). Every chain is one chunk, written
        atomically to the cache as it finishes, so an interrupted generation resumes with the
        chunks it lacks. Chain k draws its controls from the k-th child of
        ``numpy.random.SeedSequence(seed)`` spawned for this dataset, a stream no
        ``random_trajectory(n, seed=<an int>)`` call reproduces.

        Returns:
            A :class:`~ekm_lite.data.TrajectorySet`: ``y`` (C, L+1, n_y) float32, ``u``
            (C, L, 12) float32, ``head`` (C, L+1, 35) = the observations themselves (names
            ``observation_names``; the COM height first, in meters), so a model can supervise
            any of them.
        """
        return _data._simulate_dataset(self, n_steps, n_chains, seed, workers, cache, progress)

    def dataset_chain(self, index: int, n_steps: int = 500_000, n_chains: int = 50,
                      seed: int = 0) -> Trajectory:
        """Chain ``index`` of ``dataset(n_steps, n_chains, seed)``, simulated alone (the same
        numbers as that chain of the dataset)."""
        if not 0 <= index < n_chains:
            raise ValueError(f"index must be in [0, {n_chains}), got {index}")
        seeds = _data._chain_seeds(seed, n_chains)
        return self.random_trajectory(n_steps // n_chains, seeds[index])

    def _session(self, u: np.ndarray, burn: np.ndarray | None = None, frames: int = 0,
                 frame_size: tuple[int, int] = (320, 240),
                 prepare: Callable | None = None, after_observe: Callable | None = None
                 ) -> Trajectory:
        """One client: step the ``burn`` controls, call ``prepare(client, robot)``, then
        observe and step each control of ``u``, calling ``after_observe(k, client, robot)``
        after observation k (k = 0..n_steps, before step k). The restart from a saved state
        (:mod:`ekm_lite.baselines.quadruped_oracle`) is these two hooks."""
        u = u.astype(np.float32)  # stored controls = the applied ones
        client, robot, masses = self.connect()
        try:
            for control in [] if burn is None else burn:
                self._step(client, robot, control)
            if prepare is not None:
                prepare(client, robot)
            ys, coms, tips, images = [], [], [], []
            for k in range(len(u) + 1):
                y, com, tip = self._observe(client, robot, masses)
                ys.append(y)
                coms.append(com)
                tips.append(tip)
                if frames and k % frames == 0:
                    images.append(_render(client, robot, frame_size))
                if after_observe is not None:
                    after_observe(k, client, robot)
                if k == len(u):
                    break
                self._step(client, robot, u[k].astype(np.float64))
        finally:
            client.disconnect()
        return Trajectory(np.stack(ys), u, np.array(coms), np.array(tips),
                          images if frames else None)


def _edit_urdf(stock: str, body_size: tuple[float, float, float], mass: float = 12.0) -> str:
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

