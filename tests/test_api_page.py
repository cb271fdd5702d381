"""The book's API reference (book/api.md) documents exactly the public surface of ekm_lite.

The public surface is what the package ``__all__``s (and ``ekm_lite.envs.__all__``,
``ekm_lite.exercises.__all__``) list, plus the types those functions return, which the page lists
in a table of their own. The tests keep
page and code together both ways: every public name is in a table, every table entry is public,
every other name a module defines is private (a leading underscore), and the package
``__all__``s, the quadruped's controllers, the envs and the exercises together stay a surface a
course user can hold (at most 45 names).
"""

import importlib
import inspect
import pkgutil
import re
from pathlib import Path

import ekm_lite

API_PAGE = Path(__file__).resolve().parents[1] / "book" / "api.md"


def _resolve(name: str):
    """The object a dotted name refers to: attributes first (``ekm_lite.train`` is the function
    the package exports, not its module), then modules."""
    parts = name.split(".")
    try:
        obj = importlib.import_module(parts[0])
        for attr in parts[1:]:
            obj = getattr(obj, attr)
        return obj
    except AttributeError:
        pass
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


PACKAGES = ["ekm_lite", "ekm_lite.systems", "ekm_lite.nets", "ekm_lite.models",
            "ekm_lite.baselines", "ekm_lite.mpc"]


def _exported() -> dict[int, str]:
    out = {}
    for name in PUBLIC_MODULES:
        module = importlib.import_module(name)
        for n in module.__all__:
            out[id(getattr(module, n))] = f"{name}.{n}"
    return out


PUBLIC_MODULES = [*PACKAGES, "ekm_lite.envs", "ekm_lite.exercises", "ekm_lite.mpc.quadruped"]


def test_the_public_surface_is_at_most_45_names():
    names = {f"{p}.{n}" for p in PUBLIC_MODULES for n in importlib.import_module(p).__all__}
    objects = {id(_resolve(name)) for name in names}  # a re-export is one name
    assert 35 <= len(objects) <= 45, sorted(names)


def test_every_table_entry_is_public():
    exported = _exported()
    types = _types_table()
    stray = [entry for key, entry in _tabulated().items()
             if key not in exported and entry not in types and not inspect.ismodule(
                 _resolve_entry(entry))]
    assert not stray, f"book/api.md tabulates names that are not public: {stray}"


def _types_table() -> set[str]:
    """The entries of the page's last table, "The types these return"."""
    text = API_PAGE.read_text().split("## The types these return", 1)[1]
    return {line.strip() for line in text.split(":nosignatures:", 1)[1].split("..", 1)[0]
            .splitlines() if line.strip()}


def _resolve_entry(entry: str):
    try:
        return _resolve(f"ekm_lite.{entry}")
    except (ImportError, AttributeError):
        return _resolve(entry)


def test_every_public_name_is_in_a_table():
    tabulated = _tabulated()
    modules = ["ekm_lite"] + [info.name for info in
                              pkgutil.walk_packages(ekm_lite.__path__, prefix="ekm_lite.")
                              if not info.name.split(".")[-1].startswith("_")
                              and info.name != "ekm_lite.cli"]
    missing = [name for m in modules for name, obj in _public(importlib.import_module(m)).items()
               if id(obj) not in tabulated]
    assert not missing, f"book/api.md lists no autosummary entry for {missing}"
