"""The book's API reference (book/api.md) lists every public name of ekm_lite.

The page's autosummary tables are written by hand, so that each module's section can say what
belongs to it; this test keeps them complete: every name a package exports (``__all__``) and
every public function and class a module defines must be in some table.
"""

import importlib
import inspect
import pkgutil
import re
from pathlib import Path

import ekm_lite

API_PAGE = Path(__file__).resolve().parents[1] / "book" / "api.md"


def _resolve(name: str):
    """The object a dotted name refers to (a module, or an attribute of one)."""
    parts = name.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except ImportError:
            continue
        for attr in parts[cut:]:
            obj = getattr(obj, attr)
        return obj
    raise ImportError(name)


def _tabulated() -> dict[int, str]:
    """id(object) -> entry, for every entry of the page's autosummary tables."""
    found, current, in_table = {}, None, False
    for line in API_PAGE.read_text().splitlines():
        directive = re.match(r"\.\. (currentmodule|automodule|autosummary)::\s*(\S*)", line)
        if directive:
            kind, arg = directive.groups()
            in_table = kind == "autosummary"
            if kind != "autosummary":
                current = arg
            continue
        if in_table:
            if line and not line.startswith(" "):
                in_table = False
                continue
            entry = line.strip().lstrip("~")
            if not entry or entry.startswith(":"):
                continue
            try:
                obj = _resolve(f"{current}.{entry}")
            except (ImportError, AttributeError):
                obj = _resolve(entry)
            found[id(obj)] = entry
    return found


def _public(module) -> dict[str, object]:
    if hasattr(module, "__all__"):
        return {f"{module.__name__}.{n}": getattr(module, n) for n in module.__all__}
    return {f"{module.__name__}.{n}": obj for n, obj in vars(module).items()
            if not n.startswith("_") and getattr(obj, "__module__", None) == module.__name__
            and (inspect.isfunction(obj) or inspect.isclass(obj))}


def test_every_public_name_is_in_a_table():
    tabulated = _tabulated()
    modules = ["ekm_lite"] + [info.name for info in
                              pkgutil.walk_packages(ekm_lite.__path__, prefix="ekm_lite.")
                              if not info.name.split(".")[-1].startswith("_")
                              and info.name != "ekm_lite.cli"]
    missing = [name for m in modules for name, obj in _public(importlib.import_module(m)).items()
               if id(obj) not in tabulated]
    assert not missing, f"book/api.md lists no autosummary entry for {missing}"
