"""The double-well headline over training seeds: each shipped recipe retrained with other seeds.

    python benchmarks/double_well_seeds.py                 # seeds 1 and 2 of every recipe
    python benchmarks/double_well_seeds.py --kinds koopman --seeds 1
    python benchmarks/double_well_seeds.py --table         # print the stored table only

Each shipped card stores the commands that made its model (``earlier_stages``, then
``command``). This script runs the same commands with ``--seed N`` (the training data stay
seed 0; the seed draws the initial weights and the training windows), each stage in its own
checkpoint directory under ``<cache>/seeds/`` (``~/.cache/ekm_lite/seeds``), so an interrupted
run resumes where it stopped when the same command is given again. The final model is stored as
the shipped ones are (float16) and measured on the 1,000 held-out windows. Rows go to
``book/data/double_well_seeds.json`` (``{"rows": [{"kind", "seed", "median_eps0.1",
"median_eps0.2", "shipped", "wall_s"}]}``), the shipped seed's from its card. Cost on one core:
about 3, 8 and 90 minutes a seed for the traditional, Convex and Extended recipes.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path

KINDS = ("koopman", "convex", "extended")
OUT = Path(__file__).resolve().parents[1] / "book" / "data" / "double_well_seeds.json"


def stage_commands(card: dict) -> list[list[str]]:
    """The ``ekm-lite`` argument lists that made a shipped model, first stage first."""
    stages = [s["command"] for s in reversed(card.get("earlier_stages", []))]
    return [shlex.split(c)[1:] for c in [*stages, card["command"]]]


def _option(args: list[str], name: str) -> str | None:
    return args[args.index(name) + 1] if name in args else None


def _set_option(args: list[str], name: str, value: str) -> list[str]:
    if name in args:
        i = args.index(name)
        return [*args[:i + 1], value, *args[i + 2:]]
    return [*args, name, value]


def seeded(stages: list[list[str]], seed: int, root: Path, kind: str) -> list[list[str]]:
    """The stages with ``--seed``, without ``--export``, each in its own directory under
    ``root`` and each ``--init`` pointing at the previous stage's checkpoint there."""
    moved: dict[str, Path] = {}  # the card's checkpoint directory -> this seed's
    out = []
    for i, args in enumerate(stages):
        args = [a for a in args if a != "--export"] + ["--quiet"] * ("--quiet" not in args)
        args = _set_option(args, "--seed", str(seed))
        old = _option(args, "--checkpoint-dir") or f"{kind}_stage{i}"
        new = root / f"s{seed}" / Path(old).name
        moved[str(Path(old))] = new
        args = _set_option(args, "--checkpoint-dir", str(new))
        init = _option(args, "--init")
        if init is not None:
            parent = moved.get(str(Path(init).parent))
            if parent is None:
                raise ValueError(f"stage {i}: --init {init} is not an earlier stage's checkpoint")
            args = _set_option(args, "--init", str(parent / Path(init).name))
        out.append(args)
    return out


def run_recipe(kind: str, seed: int, root: Path, log) -> dict:
    """Train (or resume) one recipe at one seed and measure it; one row of the table."""
    from ekm_lite import load_checkpoint
    from ekm_lite._registry import SYSTEMS, measure
    from ekm_lite.pretrained import _as_stored, _card

    stages = seeded(stage_commands(_card("double_well", kind)), seed, root, kind)
    wall = 0.0
    for args in stages:
        done = Path(_option(args, "--checkpoint-dir")) / "stage.done"
        if done.exists():
            wall += float(done.read_text())
            continue
        log.write(f"$ ekm-lite {shlex.join(args)}\n")
        log.flush()
        start = time.perf_counter()
        subprocess.run([sys.executable, "-m", "ekm_lite.cli", *args], check=True,
                       stdout=log, stderr=subprocess.STDOUT)
        seconds = time.perf_counter() - start
        wall += seconds
        done.write_text(f"{seconds:.1f}")
    last = stages[-1]
    ckpt = Path(_option(last, "--checkpoint-dir")) / f"double_well_{kind}.ckpt"
    model = _as_stored(load_checkpoint(ckpt)[0])
    result = measure(model, SYSTEMS["double-well"])
    return {"kind": kind, "seed": seed,
            "median_eps0.1": result["stats_eps0.1"]["median"],
            "median_eps0.2": result["stats_eps0.2"]["median"],
            "shipped": False, "wall_s": round(wall, 1)}


def shipped_rows() -> list[dict]:
    from ekm_lite.pretrained import _card

    rows = []
    for kind in KINDS:
        c = _card("double_well", kind)
        rows.append({"kind": kind, "seed": c["seed"],
                     "median_eps0.1": c["stats_eps0.1"]["median"],
                     "median_eps0.2": c["stats_eps0.2"]["median"], "shipped": True,
                     "wall_s": c.get("wall_time_total_s", c["wall_time_s"])})
    return rows


def store(rows: list[dict], path: Path) -> None:
    order = {k: i for i, k in enumerate(KINDS)}
    rows = sorted(rows, key=lambda r: (order[r["kind"]], r["seed"]))
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps({"rows": rows}, indent=1) + "\n")
    os.replace(tmp, path)


def table(rows: list[dict]) -> str:
    lines = ["| model | seed | median eps 0.1 | median eps 0.2 | training (min) |",
             "|---|---|---|---|---|"]
    for r in rows:
        mark = " (shipped)" if r["shipped"] else ""
        lines.append(f"| {r['kind']} | {r['seed']}{mark} | {r['median_eps0.1']:g} | "
                     f"{r['median_eps0.2']:g} | {r['wall_s'] / 60:.0f} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kinds", nargs="+", default=list(KINDS), choices=KINDS)
    parser.add_argument("--seeds", nargs="+", type=int, default=[1, 2])
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--table", action="store_true", help="print the stored table only")
    args = parser.parse_args()
    if args.table:
        print(table(json.loads(args.out.read_text())["rows"]))
        return
    from ekm_lite.data import _cache_dir as cache_dir

    root = cache_dir() / "seeds"
    root.mkdir(parents=True, exist_ok=True)
    rows = json.loads(args.out.read_text())["rows"] if args.out.exists() else []
    rows = [r for r in rows if not r["shipped"]] + shipped_rows()
    with open(root / "log.txt", "a") as log:
        for kind in args.kinds:
            for seed in args.seeds:
                if any(r["kind"] == kind and r["seed"] == seed for r in rows):
                    continue
                rows.append(run_recipe(kind, seed, root, log))
                store(rows, args.out)
                store(rows, root / "double_well_seeds.json")  # survives a new work tree
    store(rows, args.out)
    print(table(sorted(rows, key=lambda r: (KINDS.index(r["kind"]), r["seed"]))))


if __name__ == "__main__":
    main()
