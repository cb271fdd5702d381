"""The quadruped's data: runs simulated by a process pool and cached chunk by chunk, and the
upright runs among them.

:meth:`ekm_lite.systems.Quadruped.dataset` is the entry point; this module holds what it does.
Each run (a *chain*) is one chunk: chain k draws its controls, burn-in first, from the k-th child
of ``numpy.random.SeedSequence(seed)`` (:func:`_chain_seeds`), so any chain can be simulated
again alone, in any process, bit for bit.
"""

from __future__ import annotations

import multiprocessing
import warnings
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ekm_lite._checks import check_chains
from ekm_lite.data import (
    TrajectorySet,
    _atomic_write,
    _cache_dir,
    _cache_key,
    _cached,
    _readable_npz,
)
from ekm_lite.systems import _vision60 as _v

_CHUNK_KEYS = ("y", "u", "com", "tipped")


def _chain_seeds(seed: int, n_chains: int) -> list[np.random.SeedSequence]:
    """The seeds of the ``n_chains`` chains of a dataset of seed ``seed``, in order.

    Child k does not depend on ``n_chains``: chain k of a dataset is chain k of any larger one
    of the same seed and chain length.
    """
    return np.random.SeedSequence(seed).spawn(n_chains)


def _simulate_dataset(sim, n_steps: int, n_chains: int, seed: int, workers: int, cache: bool,
                      progress: bool) -> TrajectorySet:
    """:meth:`Quadruped.dataset <ekm_lite.systems.Quadruped.dataset>` (see there)."""
    length = check_chains(n_steps, n_chains)
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    params = {**sim.params(), "n_steps": n_steps, "n_chains": n_chains, "seed": seed}
    folder = _cache_dir() / f"quadruped-chunks-{_cache_key(params)}"

    def make() -> TrajectorySet:
        seeds = _chain_seeds(seed, n_chains)
        paths = [folder / f"chain-{k:04d}.npz" for k in range(n_chains)]
        todo = [k for k in range(n_chains) if _readable_npz(paths[k], _CHUNK_KEYS) is None]
        bar = tqdm(total=n_chains, initial=n_chains - len(todo), disable=not progress,
                   desc="quadruped data", unit="chain")
        context = multiprocessing.get_context("spawn")  # fresh interpreters, no torch fork
        with ProcessPoolExecutor(min(workers, max(1, len(todo))), mp_context=context) as pool:
            jobs = [pool.submit(_write_chain, sim, seeds[k], length, paths[k]) for k in todo]
            for job in as_completed(jobs):
                job.result()
                bar.update()
        bar.close()
        chains = []  # the chunks stay in the cache folder; the assembled file is cached too
        for path in paths:
            chain = _readable_npz(path, _CHUNK_KEYS)
            if chain is None:
                raise RuntimeError(f"chunk {path} could not be read after it was written")
            chains.append(tuple(chain[k] for k in _CHUNK_KEYS))
        y, u, _, tipped = (np.stack(a) for a in zip(*chains, strict=True))
        if tipped.any():  # the widened base exists to prevent this
            warnings.warn(f"{int(tipped.sum())} of {tipped.size} states in the quadruped "
                          "data are upside down", RuntimeWarning, stacklevel=4)
        return TrajectorySet(y, u, y, _v.OBSERVATIONS, params)  # y[..., 0] is the COM height

    data = _cached(params, make) if cache else make()
    # the control box, for the models (not part of the cache key: the data do not depend on it)
    return TrajectorySet(data.y, data.u, data.head, data.head_names,
                         {**data.params, "u_max": sim.u_max})


def _write_chain(sim, seed: np.random.SeedSequence, length: int, path: Path) -> None:
    """One chain of the dataset, written atomically (runs in a worker process)."""
    traj = sim.random_trajectory(length, seed=seed)

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, y=traj.y, u=traj.u, com=traj.com.astype(np.float32),
                                tipped=traj.tipped)

    _atomic_write(path, write)


def _upright_chains(data: TrajectorySet) -> TrajectorySet:
    """The chains of a quadruped dataset in which the body never turns past vertical.

    A run that tips the widened body onto its edge or its back (its up axis at or below the
    horizon, observation ``up_z`` <= 0) is left out whole, so that every training window is of
    a robot on its feet or its belly. The dropped chains are listed in ``params``.
    """
    up_z = data.y[..., _v.OBSERVATIONS.index("up_z")]  # (C, L+1)
    keep = (up_z > 0).all(axis=1)
    dropped = [int(k) for k in np.flatnonzero(~keep)]
    params = {**data.params, "dropped_chains": dropped}
    return TrajectorySet(data.y[keep], data.u[keep], data.head[keep], data.head_names, params)
