"""core.speech.prosody.find_peaks returns what scipy.signal.find_peaks returns (the syllable rate
column keeps its bits without importing scipy.signal)."""
import numpy as np
import pytest
from scipy.ndimage import gaussian_filter1d
from scipy.signal import find_peaks as scipy_find_peaks

from core.speech.prosody import find_peaks


@pytest.mark.parametrize("kind", ["noise", "plateaus", "smooth"])
def test_same_peaks_as_scipy(kind):
    rng = np.random.default_rng({"noise": 0, "plateaus": 1, "smooth": 2}[kind])
    for _ in range(300):
        x = rng.normal(size=int(rng.integers(1, 500)))
        if kind == "plateaus":
            x = np.round(x * 2) / 2
        elif kind == "smooth":
            x = gaussian_filter1d(x * 10, rng.uniform(0.5, 5))
        prominence, distance = rng.uniform(0, 2), int(rng.integers(1, 30))
        expected = scipy_find_peaks(x, prominence=prominence, distance=distance)[0]
        np.testing.assert_array_equal(find_peaks(x, prominence, distance), expected)


def test_edges_and_flat_signals():
    assert len(find_peaks(np.zeros(10), 0.0, 1)) == 0
    assert len(find_peaks(np.array([3.0]), 0.0, 1)) == 0
    # a plateau at the end is no peak; one inside is found at its middle, rounded down
    np.testing.assert_array_equal(find_peaks(np.array([0, 1, 1, 1, 1, 0, 2, 2.0]), 0.5, 1), [2])


def test_prosody_does_not_import_scipy_signal():
    import subprocess
    import sys

    code = "import sys, core.speech.features; print('scipy.signal' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
