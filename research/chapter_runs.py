"""Execute chapters again and again with nbclient (the executor of nbmake and jupyter-book).

    python benchmarks/chapter_runs.py                      # the widget chapters, 5 runs
    python benchmarks/chapter_runs.py --runs 3 book/07_mpc.ipynb

Prints one row per run and chapter: the wall time and the slowest cell. A lost kernel message
shows as a cell that takes about the cell timeout (600 s in book/_config.yml) while the kernel
sits idle: the stall that ekm_lite.widgets now avoids (see its module docstring).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import nbclient
import nbformat

from ekm_lite.tables import markdown_table

BOOK = Path(__file__).resolve().parents[1] / "book"
WIDGET_CHAPTERS = [BOOK / "01_koopman_and_the_double_well.ipynb",
                   BOOK / "05_double_well_results.ipynb"]


def run_once(path: Path, timeout: int) -> tuple[float, int, float]:
    """(wall seconds, index of the slowest cell, its seconds) of one execution of a chapter."""
    nb = nbformat.read(path, as_version=4)
    started: dict[int, float] = {}
    took: dict[int, float] = {}

    def on_start(cell, cell_index, **_):
        started[cell_index] = time.perf_counter()

    def on_complete(cell, cell_index, **_):
        took[cell_index] = time.perf_counter() - started[cell_index]

    client = nbclient.NotebookClient(nb, timeout=timeout, kernel_name="python3",
                                     resources={"metadata": {"path": str(path.parent)}},
                                     on_cell_execute=on_start, on_cell_executed=on_complete)
    begin = time.perf_counter()
    client.execute()
    slowest = max(took, key=took.get)
    return time.perf_counter() - begin, slowest, took[slowest]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("chapters", nargs="*", type=Path, default=WIDGET_CHAPTERS)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--timeout", type=int, default=600, help="seconds a cell may take")
    args = parser.parse_args()
    rows = []
    for run in range(1, args.runs + 1):
        for chapter in args.chapters:
            wall, cell, seconds = run_once(chapter, args.timeout)
            rows.append([run, chapter.name, f"{wall:.1f}", cell, f"{seconds:.1f}"])
            print(f"run {run}, {chapter.name}: {wall:.1f} s", flush=True)
    print(markdown_table(["run", "chapter", "wall (s)", "slowest cell", "its time (s)"], rows))


if __name__ == "__main__":
    main()
