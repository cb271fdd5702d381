"""The A/B recorder of the research scripts: rows written at the same time all land.

Part of the research record (see ``research/README.md``), not collected by the main ``pytest``
run (``testpaths = ["tests"]``).
"""

import json
import subprocess
import sys
from pathlib import Path

RESEARCH = Path(__file__).resolve().parents[1]

WRITE_ROW = """
import argparse, sys
from pathlib import Path
sys.path.insert(0, sys.argv[1])
from _record import record_row
args = argparse.Namespace(name=sys.argv[3], lever="", baseline="")
record_row(Path(sys.argv[2]), args, {"value": sys.argv[3]})
"""


def test_rows_recorded_at_once_are_all_kept(tmp_path, monkeypatch):
    monkeypatch.setenv("EKM_LITE_CACHE", str(tmp_path / "cache"))  # where the lock goes
    path = tmp_path / "ab.json"
    names = [f"run {k}" for k in range(8)]
    jobs = [subprocess.Popen([sys.executable, "-c", WRITE_ROW, str(RESEARCH), str(path), n])
            for n in names]
    assert [job.wait(timeout=120) for job in jobs] == [0] * len(names)
    rows = json.loads(path.read_text())
    assert sorted(r["name"] for r in rows) == names
    assert all(r["value"] == r["name"] for r in rows)
