"""What a benchmark stores beside its numbers: the command that made them and the machine."""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import json
import os
import platform
import shlex
import sys
from pathlib import Path

from ekm_lite.data import atomic_write, cache_dir


def store(path: Path, record: dict, workers: int | None = None) -> None:
    """Write ``record`` as JSON (atomically) with the running command and the hardware added."""
    hardware = f"{platform.machine()}, {os.cpu_count()} cores"
    if workers is not None:
        hardware += f", {workers} worker processes"
    full = {**record, "command": "python " + " ".join(map(shlex.quote, sys.argv)),
            "hardware": hardware}
    atomic_write(Path(path), lambda tmp: tmp.write_text(json.dumps(full, indent=1)))


def ab_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of an A/B recorder: the run's name, lever, baseline and checkpoint, --show."""
    parser.add_argument("--name")
    parser.add_argument("--lever", default="")
    parser.add_argument("--baseline", default="")
    parser.add_argument("--checkpoint", type=Path)
    parser.add_argument("--show", action="store_true", help="print the stored table only")


@contextlib.contextmanager
def _locked(path: Path):
    """Hold an exclusive lock for ``path`` (a lock file in the cache, since ``atomic_write``
    replaces the file itself), so recorders finishing at once do not lose each other's rows."""
    lock = cache_dir() / "locks" / f"{path.name}.lock"
    lock.parent.mkdir(parents=True, exist_ok=True)
    with open(lock, "w") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)  # released when the file closes
        yield


def record_row(path: Path, args: argparse.Namespace, measured: dict | None) -> list[dict]:
    """The A/B rows stored in ``path``; with ``measured`` (the numbers of a run), the row of
    ``args.name``, ``args.lever`` and ``args.baseline`` replaces the stored row of that name
    and the file is written back atomically, under a lock."""
    with _locked(path):
        rows = json.loads(path.read_text()) if path.exists() else []
        if measured is not None:
            row = {"name": args.name, "lever": args.lever, "baseline": args.baseline, **measured}
            rows = [r for r in rows if r["name"] != row["name"]] + [row]
            atomic_write(path, lambda tmp: tmp.write_text(json.dumps(rows, indent=1) + "\n"))
    return rows
