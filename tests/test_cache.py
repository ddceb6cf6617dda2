"""The disk cache of static solutions: what it returns is what was solved, a changed parameter or
a changed source file misses it, and a cache that cannot be written is no error."""

import numpy as np
import pytest

import wilberviz.solver.pendulum.cache as cache_mod
import wilberviz.solver.pendulum.model_card as model_card_mod
from wilberviz.solver.pendulum.cache import Cache
from wilberviz.solver.pendulum.model import Pendulum, tangent_stiffness
from wilberviz.solver.pendulum.model_card import cached_card
from wilberviz.solver.pendulum.params import Parameters
from wilberviz.solver.solvers.statics import StaticSolver


def test_store_load_and_misses(tmp_path, monkeypatch):
    c = Cache(tmp_path)
    assert c.load("x", (1, 2)) is None
    c.save("x", (1, 2), a=np.arange(4.0))
    assert np.array_equal(c.load("x", (1, 2))["a"], np.arange(4.0))
    assert c.load("x", (1, 3)) is None and c.load("y", (1, 2)) is None
    # another source of the solver package: another key
    monkeypatch.setattr(cache_mod, "source_fingerprint", lambda: "changed")
    assert c.load("x", (1, 2)) is None
    blocked = tmp_path / "file"
    blocked.write_text("")
    Cache(blocked / "sub").save("x", 1, a=np.zeros(1))        # a file where the folder should be
    assert Cache(None).load("x", (1, 2)) is None
    monkeypatch.setenv("WILBERVIZ_CACHE_DIR", "off")
    assert Cache.default().directory is None


def test_equilibrium_and_stiffness_from_the_cache_are_the_solved_ones(tmp_path, monkeypatch):
    c = Cache(tmp_path)
    model = Pendulum(Parameters().with_values(discretization={"elements": 100}))
    eq = model.static_equilibrium(cache=c)
    K = tangent_stiffness(model, eq, cache=c)

    def no_solve(*args, **kw):
        raise AssertionError("solved again instead of loading the cache")

    monkeypatch.setattr(StaticSolver, "newton", no_solve)           # (the continuation calls it as well)
    again = model.static_equilibrium(cache=c)
    assert np.array_equal(again.q, eq.q) and np.array_equal(again.la, eq.la)
    assert (again.iterations, again.load_steps) == (eq.iterations, eq.load_steps)
    assert np.array_equal(tangent_stiffness(model, again, cache=c), K)
    # the eccentricity changes the inertia only: the same entry; gravity changes the equilibrium
    other_e = Pendulum(Parameters().with_values(discretization={"elements": 100}, bob={"eccentricity": 0.02}))
    assert np.array_equal(other_e.static_equilibrium(cache=c).q, eq.q)
    weaker = Pendulum(Parameters().with_values(discretization={"elements": 100}, environment={"gravity": 9.0}))
    with pytest.raises(AssertionError, match="solved again"):
        weaker.static_equilibrium(cache=c)


def test_the_key_covers_every_folder_of_the_physics():
    # a change of the beam's kernels or of the integrator must miss the cache, not only one of pendulum/
    names = {p.relative_to(cache_mod.SOLVER_ROOT).as_posix() for p in cache_mod.sources()}
    assert {"parts/_beam_kernels.py", "solvers/generalized_alpha.py", "discretization/bspline.py",
            "pendulum/model.py"} <= names


def test_model_card_from_the_cache_is_the_computed_one(tmp_path, monkeypatch):
    c = Cache(tmp_path)
    params = Parameters().with_values(discretization={"elements": 100})
    first = cached_card(params, cache=c)
    assert not first.from_cache

    def no_card(*args, **kw):
        raise AssertionError("computed again instead of loading the cache")

    monkeypatch.setattr(model_card_mod, "model_card", no_card)
    again = cached_card(params, cache=c)
    assert again.from_cache and again.to_json() == first.to_json() and again.fit == first.fit
    with pytest.raises(AssertionError, match="computed again"):           # another bob: another card
        cached_card(params.with_values(bob={"eccentricity": 0.02}), cache=c)
