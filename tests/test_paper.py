"""``wilberviz paper`` computes its two runs side by side, the second in a process of its own
(wilberviz/paper.py): the same states as one after the other, and Ctrl-C stops both."""

import json
import os
import signal
import time

import numpy as np
import pytest
from test_browser import group_gone, start_command

from wilberviz.paper import _label, _results, _run, reproduce_fig3
from wilberviz.progress import ctrl_c_between_steps
from wilberviz.solver.pendulum.model_card import model_card
from wilberviz.solver.pendulum.params import Parameters
from wilberviz.solver.studies.simulation import RunSettings


@pytest.mark.slow
def test_the_run_beside_computes_what_this_process_computes(tmp_path):
    # released twisted, so that the bob's inertia (the two runs' only difference) shows within 0.05 s
    params = Parameters()
    st = RunSettings(t_end=0.05, dt=5e-4, fps=200.0, start="equilibrium", displacement=0.01, twist=0.1)
    summary = reproduce_fig3(params, st, tmp_path)
    card, _, _ = model_card(params)
    tuned = params.with_values(bob={"eccentricity": card.tuning_eccentricity_mm * 1e-3})
    with ctrl_c_between_steps():
        here = _results(tuned, *_run(tuned, st, _label("tuned", tuned)), card)
    got = np.loadtxt(tmp_path / "fig3.csv", delimiter=",", skiprows=1)
    every = max(1, round(1e-3 / st.dt))
    alpha = here["traj"].column("alpha")[::every][: len(got)]
    # the same states to the Newton tolerance's reach (1e-7 m increments; not bit for bit: in the suite
    # the two processes' runs once differed in their last digits, untraced): 1e-6 rad, where the
    # paper's inertia beside it has turned the bob differently, by 3e-4 rad
    np.testing.assert_allclose(got[:, 4], alpha, rtol=0, atol=1e-6)
    assert np.abs(got[:, 2] - alpha).max() > 1e-4
    assert summary["runs"]["tuned"]["eccentricity_mm"] == pytest.approx(card.tuning_eccentricity_mm)


@pytest.mark.slow
@pytest.mark.parametrize("after", [3.0, 0.0])
def test_ctrl_c_stops_both_runs(tmp_path, after):
    # after 3 s both runs step; at once the run beside's process is still importing (seconds on a slow
    # host), where an interpreter that had not begun with SIGINT ignored printed a KeyboardInterrupt's
    # traceback (seen in CI; reproduced here twice in two tries)
    out = tmp_path / "fig"
    proc = start_command("paper", "--out", str(out), "--t-end", "20", start_new_session=True)
    try:
        seen = ""
        while "steps/s" not in seen:              # the first run's bar
            chunk = proc.stderr.read(64)
            assert chunk, "paper ended before its progress bar"
            seen += chunk
        time.sleep(after)
        os.killpg(proc.pid, signal.SIGINT)        # as Ctrl-C in a terminal: the whole process group
        t0 = time.monotonic()
        _, err = proc.communicate(timeout=60)
        assert time.monotonic() - t0 < 20         # both stop between time steps
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, err
    err = seen + err
    assert "interrupted: the figure needs whole runs, nothing was written" in err and "Traceback" not in err, err
    assert not (out / "summary.json").exists()
    assert group_gone(proc.pid), "a process of the command's group outlived it"   # the run beside's too


def test_summary_holds_both_runs_computed_side_by_side(tmp_path):
    # the quick suite's pass through the second process (the slow test above compares its states)
    summary = reproduce_fig3(Parameters(), RunSettings(t_end=2e-3, dt=5e-4, fps=1000.0), tmp_path)
    assert set(summary["runs"]) == {"paper", "tuned"}
    assert json.loads((tmp_path / "summary.json").read_text())["runs"].keys() == summary["runs"].keys()
