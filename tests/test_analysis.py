"""The trajectory analysis's own peak finder (wilberviz.solver.studies.analysis.first_peak, which
tune's runs use so that they need not import scipy.signal) against scipy.signal.find_peaks."""

import numpy as np
import pytest
from scipy.signal import find_peaks

from wilberviz.solver.studies.analysis import first_peak, moving_average


@pytest.mark.parametrize("kind", ["walk", "plateaus", "smoothed"])
def test_first_peak_is_find_peaks_first_peak(kind):
    rng = np.random.default_rng({"walk": 1, "plateaus": 2, "smoothed": 3}[kind])
    for _ in range(500):
        y = rng.normal(size=int(rng.integers(2, 300))).cumsum()
        if kind == "plateaus":
            y = np.round(2 * y) / 2                 # flat tops and flat steps: find_peaks' middle of a plateau
        elif kind == "smoothed":
            y = moving_average(y, int(rng.integers(1, 10)))
        prominence = float(rng.uniform(0.0, 3.0))
        peaks, _ = find_peaks(y, prominence=prominence)
        assert first_peak(y, prominence) == (int(peaks[0]) if len(peaks) else None)


def test_first_peak_of_a_beat_is_its_first_maximum():
    t = np.linspace(0.0, 20.0, 4001)
    share = np.sin(np.pi * t / 11.34) ** 2            # the twist share of an ideal beat of period 11.34 s
    assert t[first_peak(share, 0.1)] == pytest.approx(11.34 / 2, abs=t[1])
    assert first_peak(share[:1400], 0.5) is None       # by t = 7 s it has fallen by 0.13 only
    assert first_peak(share[:1400], 0.1) == first_peak(share, 0.1)
