"""The docstring examples of every module of the app (wilberviz) and the physics (wilberviz.solver).

Each module is imported by its installed dotted name (pkgutil.walk_packages), so it runs once and under
the name the rest of the code uses. (pytest's --doctest-modules on the folders would import solver/ a
second time, as a top-level package called ``solver``.)
"""

import doctest
import importlib
import pkgutil
from pathlib import Path

import pytest

import wilberviz
import wilberviz.solver


def module_names() -> list[str]:
    names = set()
    for package in (wilberviz, wilberviz.solver):
        names.add(package.__name__)
        names.update(m.name for m in pkgutil.walk_packages(package.__path__, package.__name__ + "."))
    return sorted(names)


MODULES = module_names()


def test_the_walk_finds_both_trees():
    assert "wilberviz.cli" in MODULES and "wilberviz.solver.system" in MODULES
    assert not any(name.split(".")[0] == "solver" for name in MODULES)


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(name)
    tests = [t for t in doctest.DocTestFinder().find(module, name) if t.examples]
    if ">>>" in Path(module.__file__).read_text():
        # the module shows examples: the finder must see them (else this test would pass unrun)
        assert tests, f"{name} has '>>>' in its source but no docstring example was found"
    report = []
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS)
    for test in tests:
        runner.run(test, out=report.append)
    result = runner.summarize(verbose=False)
    assert result.failed == 0, "".join(report)
