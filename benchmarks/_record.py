"""What a benchmark stores beside its numbers: the command that made them and the machine."""

from __future__ import annotations

import json
import os
import platform
import shlex
import sys
from pathlib import Path

from ekm_lite.data import atomic_write


def store(path: Path, record: dict, workers: int | None = None) -> None:
    """Write ``record`` as JSON (atomically) with the running command and the hardware added."""
    hardware = f"{platform.machine()}, {os.cpu_count()} cores"
    if workers is not None:
        hardware += f", {workers} worker processes"
    full = {**record, "command": "python " + " ".join(map(shlex.quote, sys.argv)),
            "hardware": hardware}
    atomic_write(Path(path), lambda tmp: tmp.write_text(json.dumps(full, indent=1)))
