"""The start of a step's Newton iteration (wilberviz.solver.solvers.prediction.History).

References: closed-form signals the extrapolations are exact for (a straight line plus geometric
modes for the recurrence, polynomials for the others), and the integrator's converged states, which
must not depend on where the iteration starts.
"""

import numpy as np
import pytest
from test_integrator import SCALES, THETA0, CartesianPendulum

from wilberviz.solver.solvers.generalized_alpha import GeneralizedAlpha, NewtonOptions
from wilberviz.solver.solvers.prediction import History


def modes(j: float) -> np.ndarray:
    """Three unknowns: a line plus three damped oscillations (six geometric modes), shared between them
    with different amplitudes and phases, as a linear system's free vibration at a fixed step."""
    osc = [0.97**j * np.cos(0.3 * j), 0.9**j * np.sin(1.1 * j + 0.4), 0.8**j * np.cos(2.5 * j)]
    mix = np.array([[1.0, 0.5, -0.2], [0.3, -1.0, 0.8], [-0.7, 0.2, 1.0]])
    return np.array([2.0, -1.0, 0.5]) + 0.01 * j + mix @ osc


def fed(signal, n, **options) -> History:
    h = History(np.array([1.0, 2.0, 0.5]), **options)
    for j in range(n):
        h.push(float(j), signal(j), j + 1.0, signal(j + 1))
    return h


def test_the_recurrence_is_exact_for_a_line_plus_as_many_modes_as_its_order():
    h = fed(modes, 30, order=6)
    # exact up to the rounding of the fit's normal equations, which square the condition of its
    # strongly correlated lags (1.6e-11 here against amplitudes of 1)
    assert np.abs(h.predict(30.0, modes(30), "autoregressive") - modes(31)).max() < 1e-9
    assert np.abs(h.predict(30.0, modes(30), "quadratic") - modes(31)).max() > 1e-3
    # with fewer coefficients than modes it cannot be exact
    low = fed(modes, 30, order=2)
    assert np.abs(low.predict(30.0, modes(30), "autoregressive") - modes(31)).max() > 1e-4


@pytest.mark.parametrize("kind,degree", [("constant", 0), ("linear", 1), ("quadratic", 2)])
def test_polynomial_extrapolations_are_exact_to_their_degree(kind, degree):
    poly = lambda j: np.array([1.0, -2.0, 0.5]) * (1.0 + j) ** degree      # noqa: E731
    h = fed(poly, 5)
    assert np.allclose(h.predict(5.0, poly(5), kind), poly(6), rtol=1e-12)
    if degree:
        bent = lambda j: np.array([1.0, -2.0, 0.5]) * (1.0 + j) ** (degree + 1)   # noqa: E731
        assert not np.allclose(fed(bent, 5).predict(5.0, bent(5), kind), bent(6), rtol=1e-3)


def test_too_short_a_history_falls_back_to_the_next_simpler_extrapolation():
    line = lambda j: np.array([1.0, 2.0, 3.0]) + j      # noqa: E731
    h = fed(line, 1)                                       # two states: the line, exactly
    assert np.allclose(h.predict(1.0, line(1), "autoregressive"), line(2))
    assert np.allclose(fed(line, 0).predict(0.0, line(0), "autoregressive"), line(0))   # nothing to go by


def test_a_state_that_does_not_end_the_history_starts_it_again():
    h = fed(modes, 30)
    other = modes(30) + 1e-3             # the same time, another state: a rejected step's substeps
    assert np.array_equal(h.predict(30.0, other, "autoregressive"), other)
    assert np.array_equal(h.predict(29.0, modes(29), "autoregressive"), modes(29))    # not its end
    h.push(30.0, other, 31.0, modes(31))
    assert h.nd == 0 and len(h.x) == 2 and np.allclose(h.predict(31.0, modes(31), "linear"),
                                                        2 * modes(31) - other)


def test_the_parabola_is_taken_where_it_has_missed_less():
    h = fed(modes, 30)
    starts = []
    for j in range(30, 34):          # the motion goes on along the parabola: its misses are zero
        x0 = h.x[0]
        parabola = 3.0 * h.x[0] - 3.0 * h.x[1] + h.x[2]
        starts.append(np.array_equal(h.predict(float(j), x0, "autoregressive"), parabola))
        h.push(float(j), x0, j + 1.0, parabola)
    assert h.misses[0] == 0.0 and h.misses[1] > 0.0
    assert starts == [False, True, True, True]     # the recurrence first (no misses yet), then the parabola


def test_the_converged_steps_do_not_depend_on_the_start_of_the_iteration():
    # Newton converges to the step's solution from any start near it: the same states to 1e-10 of the
    # pendulum's length (its tolerance is 1e-14), while the iterations differ
    dae = CartesianPendulum()
    finals, iterations = [], []
    for kind in ("constant", "quadratic", "autoregressive"):
        ig = GeneralizedAlpha(dae, 1e-2, 0.5, newton=NewtonOptions(qtol=1e-14, rtol=1e-12, gtol=1e-13,
                                                                   predictor=kind), scales=SCALES)
        s = ig.initial_state(0.0, np.array([np.sin(THETA0), -np.cos(THETA0)]), np.zeros(2))
        states = list(ig.integrate(s, 1.0))
        finals.append(np.array([s.q for s in states]))
        iterations.append(ig.stats.iterations)
    assert np.abs(finals[1] - finals[0]).max() < 1e-10 and np.abs(finals[2] - finals[0]).max() < 1e-10
    assert iterations[2] < iterations[0]


def test_bad_predictor_is_named():
    with pytest.raises(ValueError, match="predictor = 'cubic'.*autoregressive"):
        NewtonOptions(predictor="cubic")
