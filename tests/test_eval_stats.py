"""Confidence intervals and match summaries against hand-computed values."""

import math

import numpy as np
import pytest

from agilepe.eval.stats import mean_ci, wilson
from agilepe.eval.table import markdown, summarize


def test_mean_ci_by_hand():
    m, h = mean_ci([1.0, 2.0, 3.0, 4.0])
    assert m == 2.5
    # sample std of 1..4 = sqrt(5/3); half-width = 1.96 · s / sqrt(4)
    assert h == pytest.approx(1.959963984540054 * math.sqrt(5 / 3) / 2)
    assert math.isnan(mean_ci([0.3])[1])
    with pytest.raises(ValueError):
        mean_ci([])


def test_wilson_by_hand():
    p, lo, hi = wilson(5, 10)
    assert p == 0.5
    # Wilson, z = 1.96, n = 10, p = 0.5: centre 0.5, half-width 0.2659
    assert lo == pytest.approx(0.2366, abs=1e-4) and hi == pytest.approx(0.7634, abs=1e-4)
    p0, lo0, hi0 = wilson(0, 20)
    assert (p0, lo0) == (0.0, 0.0) and 0.1 < hi0 < 0.2
    with pytest.raises(ValueError):
        wilson(3, 2)


def test_summarize_and_markdown():
    r = {
        "in_fov_rate": np.array([0.2, 0.4, 0.6, 0.8]),
        "capture": np.array([True, False, False, False]),
        "out_of_bounds": np.array([False, False, False, True]),
        "pursuer_oob": np.array([False, False, False, True]),
        "evader_oob": np.zeros(4, bool),
        "mean_distance": np.array([1.0, 2.0, 3.0, 4.0]),
        "smoothness": np.zeros(4),
        "length": np.full(4, 1250),
        "pursuer_du": np.array([0.1, 0.2, 0.3, 0.4]),
        "evader_du": np.zeros(4),
    }
    row = summarize(r, 0.016)
    assert row["pursuer_du"] == pytest.approx(0.25) and row["evader_du"] == 0.0
    assert row["episodes"] == 4 and row["in_fov_rate"] == pytest.approx(0.5)
    assert row["capture"] == 0.25 and row["evader_oob"] == 0.0 and row["mean_distance"] == 2.5
    assert row["mean_length_s"] == pytest.approx(20.0)
    text = markdown([{"pursuer": "scripted:pn", "evader": "scripted:flee", **row}])
    assert "| pn | 0.500 ±" in text and "25 / 25" in text
