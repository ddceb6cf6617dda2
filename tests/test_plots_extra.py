"""matplotlib is the `plots` extra: without it the core runs, and `paper` and `sweep` say in one line how
to install it, before any simulation."""

import subprocess
import sys

import pytest

# the command line with matplotlib made unimportable (None in sys.modules)
WITHOUT_MATPLOTLIB = ("import runpy, sys; sys.modules['matplotlib'] = None; sys.argv = ['wilberviz', *sys.argv[1:]]; "
                      "runpy.run_module('wilberviz.cli', run_name='__main__')")


def without_matplotlib(*args):
    return subprocess.run([sys.executable, "-c", WITHOUT_MATPLOTLIB, *args], capture_output=True, text=True,
                          timeout=300)


@pytest.mark.parametrize("command", [["paper", "--t-end", "0.01"], ["sweep", "--eccentricity", "5:6:1"]])
def test_paper_and_sweep_say_how_to_install_matplotlib(tmp_path, command):
    r = without_matplotlib(command[0], "--out", str(tmp_path / "out"), *command[1:])
    assert r.returncode != 0
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert 'pip install "wilberviz[plots]"' in lines[0] and "matplotlib" in lines[0]
    assert not (tmp_path / "out" / "fig3.csv").exists() and not (tmp_path / "out" / "sweep.csv").exists()


@pytest.mark.slow
def test_every_module_imports_without_matplotlib():
    code = ("import importlib, pkgutil, sys; sys.modules['matplotlib'] = None; import wilberviz, wilberviz.solver\n"
            "for pkg in (wilberviz, wilberviz.solver):\n"
            "    for m in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + '.'):\n"
            "        importlib.import_module(m.name)\n"
            "print(len(sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
