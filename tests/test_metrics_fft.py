"""The Wk weighting runs on numpy.fft (importing scipy.fft cost a 10 s run 0.25 s, issue 17), with the
transform lengths and bits scipy.fft gave."""
from __future__ import annotations

import numpy as np
import pytest
from scipy import fft as scipy_fft

from mrcosim import metrics


def test_next_fast_len_is_scipys_for_real_transforms():
    ns = list(range(1, 20_001)) + [10 ** 6 + 1, 123_456_789, 2 ** 40 + 1]
    assert [metrics.next_fast_len(n) for n in ns] == [scipy_fft.next_fast_len(n, real=True) for n in ns]


def _scipy_weighted(x, fs, weighting):
    """weighted_signal as it was written with scipy.fft."""
    import math
    pad = int(math.ceil(metrics._PAD_TIME_CONSTANTS / metrics._slowest_decay_rate(weighting) * fs))
    m = scipy_fft.next_fast_len(x.size + pad, real=True)
    response = metrics.frequency_response(scipy_fft.rfftfreq(m, 1.0 / fs), weighting)
    return scipy_fft.irfft(scipy_fft.rfft(x, m) * response, m)[: x.size]


@pytest.mark.parametrize("n, fs", [(10_001, 1000.0), (9001, 1000.0), (2, 500.0), (4097, 2000.0), (100_001, 1000.0)])
@pytest.mark.parametrize("weighting", ["Wk", "Wd"])
def test_weighted_signal_is_bit_identical_to_the_scipy_fft_version(n, fs, weighting):
    x = np.random.default_rng(n).standard_normal(n)
    assert metrics.weighted_signal(x, fs, weighting).tobytes() == _scipy_weighted(x, fs, weighting).tobytes()


@pytest.mark.parametrize("n", [2, 3, 997, 1000, 10_007])
def test_periodic_weighted_rms_is_bit_identical_to_the_scipy_fft_version(n):
    import math
    x = np.random.default_rng(n).standard_normal(n)
    spectrum = scipy_fft.rfft(x)
    gain = np.abs(metrics.frequency_response(scipy_fft.rfftfreq(n, 1e-3), "Wk"))
    fold = np.full(spectrum.size, 2.0)
    fold[0] = 1.0
    if n % 2 == 0:
        fold[-1] = 1.0
    expected = math.sqrt(float(np.sum(fold * np.abs(gain * spectrum) ** 2)) / n ** 2)
    assert metrics.weighted_rms(x, 1000.0, "Wk", method="periodic") == expected
