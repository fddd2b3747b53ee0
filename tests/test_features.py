"""The impedance tasks' IGMM feature layout (sims.features): X_t = [S_{t-1}, f_t]."""

import numpy as np
import pytest

from sims import features


def test_feature_vector_layout():
    xd, fp, fn, u = (np.full(3, v, np.float32) for v in (1.0, 2.0, 3.0, 4.0))
    np.testing.assert_array_equal(np.asarray(features.feature_vector(xd, fp, fn)), [1] * 3 + [2] * 3 + [3] * 3)
    x12 = np.asarray(features.feature_vector(xd, fp, fn, u))
    np.testing.assert_array_equal(x12, [1] * 3 + [2] * 3 + [4] * 3 + [3] * 3)
    assert x12.shape == (features.FEATURE_DIM_EFFERENT,)
    assert features.OUT_IDX_EFFERENT == (9, 10, 11) and features.IN_IDX == tuple(range(6))
    batch = features.feature_vector(np.zeros((5, 3)), np.zeros((5, 3)), np.zeros(3))
    assert batch.shape == (5, 9)
    np.testing.assert_array_equal(np.asarray(features.state_vector(xd, fp, u)), [1] * 3 + [2] * 3 + [4] * 3)


def test_features_reject_bad_input():
    with pytest.raises(ValueError, match="f_now must have shape"):
        features.feature_vector(np.zeros(3), np.zeros(3), np.zeros(2))
    with pytest.raises(ValueError, match="f must be finite"):
        features.state_vector(np.zeros(3), np.array([0.0, np.nan, 0.0]))
