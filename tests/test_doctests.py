"""The docstring examples of every ekm_lite module, run as doctests: one test per module.

The modules are found with pkgutil, so a new module or a new example is picked up without
touching this file. Examples marked ``# doctest: +SKIP`` stay skipped (they need a trained model,
data that is not at hand, or minutes). A module whose examples need an optional dependency that
is missing is skipped, naming the extra that installs it; a module without examples passes.
"""

import doctest
import importlib
import importlib.util
import io
import pkgutil

import pytest

import ekm_lite

# module (or package: its submodules too) -> (the imports its examples need, the extra)
OPTIONAL = {
    "ekm_lite.systems.quadruped": (("pybullet",), "sim"),
    "ekm_lite.mpc": (("casadi", "cvxpy"), "mpc"),
    "ekm_lite.plotting": (("matplotlib",), "plot"),
    "ekm_lite.widgets": (("ipywidgets", "matplotlib"), "plot"),
}

MODULES = ["ekm_lite"] + sorted(
    info.name for info in pkgutil.walk_packages(ekm_lite.__path__, prefix="ekm_lite."))

#: Modules whose docstrings hold examples that run (not all marked SKIP). Losing them (a
#: docstring rewritten without its example, an example marked SKIP, a module renamed) fails
#: :func:`test_a_module_with_examples_keeps_them`; :func:`test_docstring_examples` cannot
#: catch it, since a module without examples passes there.
WITH_EXAMPLES = (
    "ekm_lite.baselines.carleman", "ekm_lite.baselines.dictionaries", "ekm_lite.baselines.edmd",
    "ekm_lite.baselines.hold", "ekm_lite.checkpoint", "ekm_lite.data", "ekm_lite.diagnose",
    "ekm_lite.evaluate", "ekm_lite.loss", "ekm_lite.metrics", "ekm_lite.models.bounding",
    "ekm_lite.mpc", "ekm_lite.nets.control_map", "ekm_lite.nets.cubic_map",
    "ekm_lite.nets.icnn", "ekm_lite.nets.mlp", "ekm_lite.plotting", "ekm_lite.systems.double_well",
    "ekm_lite.systems.quadruped", "ekm_lite.tables", "ekm_lite.train",
)


def _examples(module_name: str) -> list[doctest.DocTest]:
    """The doctests of a module that hold at least one example not marked SKIP."""
    module = importlib.import_module(module_name)  # optional dependencies are imported lazily
    return [test for test in doctest.DocTestFinder().find(module, module_name)
            if any(not example.options.get(doctest.SKIP) for example in test.examples)]


def _missing(module_name: str) -> tuple[list[str], str]:
    for prefix, (imports, extra) in OPTIONAL.items():
        if module_name == prefix or module_name.startswith(prefix + "."):
            return [name for name in imports if importlib.util.find_spec(name) is None], extra
    return [], ""


@pytest.mark.parametrize("module_name", WITH_EXAMPLES)
def test_a_module_with_examples_keeps_them(module_name):
    assert module_name in MODULES, f"{module_name} is gone: update WITH_EXAMPLES"
    assert _examples(module_name), f"{module_name} lost its docstring examples"


@pytest.mark.parametrize("module_name", MODULES)
def test_docstring_examples(module_name, tmp_path, monkeypatch):
    # examples may generate and cache data: in a cache of their own, not the session's one
    # that other tests count files in
    monkeypatch.setenv("EKM_LITE_CACHE", str(tmp_path / "cache"))
    tests = _examples(module_name)
    if not tests:
        return
    missing, extra = _missing(module_name)
    if missing:
        pytest.skip(f"{module_name}: its examples need {', '.join(missing)}, which is not "
                    f"installed (pip install 'ekm_lite[{extra}]')")
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS)
    report = io.StringIO()
    for test in tests:
        runner.run(test, out=report.write)
    if runner.failures:
        pytest.fail(f"{runner.failures} of {runner.tries} examples in {module_name} failed:\n\n"
                    f"{report.getvalue()}", pytrace=False)
