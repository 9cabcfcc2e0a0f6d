"""The shared argument validators (mbpg.validation): what they accept, return and how they refuse."""

import numpy as np
import pytest

from mbpg.validation import check_covariance, check_discount, check_matrix, check_mean, check_symmetric


def test_check_matrix_promotes_scalars_and_checks_shape_and_finiteness():
    np.testing.assert_array_equal(check_matrix(2, name="A"), [[2.0]])
    arr = check_matrix([[1, 2], [3, 4]], name="A", shape=(2, 2))
    assert arr.dtype == np.float64 and arr.shape == (2, 2)
    with pytest.raises(ValueError, match=r"A: expected a matrix \(2-d array\), got shape \(3,\)"):
        check_matrix([1, 2, 3], name="A")
    with pytest.raises(ValueError, match=r"B: expected shape \(2, 2\), got shape \(2, 3\)"):
        check_matrix(np.zeros((2, 3)), name="B", shape=(2, 2))
    with pytest.raises(ValueError, match="K: expected finite values"):
        check_matrix([[np.nan]], name="K")


def test_check_symmetric_symmetrises_and_refuses_asymmetric_or_indefinite():
    q = np.array([[2.0, 1.0], [1.0 + 1e-12, 2.0]])
    out = check_symmetric(q, name="Q", definite=True)
    np.testing.assert_array_equal(out, out.T)
    np.testing.assert_array_equal(check_symmetric(0, name="Q", definite=False), [[0.0]])
    with pytest.raises(ValueError, match="Q: expected a square matrix, got shape"):
        check_symmetric(np.zeros((2, 3)), name="Q", definite=False)
    with pytest.raises(ValueError, match="Q: expected a symmetric matrix"):
        check_symmetric([[1.0, 1.0], [0.0, 1.0]], name="Q", definite=False)
    with pytest.raises(ValueError, match="R: expected a positive definite matrix, got smallest eigenvalue 0"):
        check_symmetric(np.zeros((1, 1)), name="R", definite=True)
    with pytest.raises(ValueError, match="Q: expected a positive semi-definite matrix, got smallest eigen"):
        check_symmetric(-np.eye(2), name="Q", definite=False)
    with pytest.raises(ValueError, match=r"M: expected shape \(3, 3\), got shape \(2, 2\)"):
        check_symmetric(np.eye(2), name="M", shape=(3, 3), definite=False)


def test_check_discount_accepts_the_half_open_unit_interval():
    assert check_discount(1) == 1.0 and isinstance(check_discount(1), float)
    assert check_discount(0.5) == 0.5
    for bad in (0.0, 1.5, -0.1, float("nan")):
        with pytest.raises(ValueError, match=r"discount: expected a number in \(0, 1\]"):
            check_discount(bad)
    with pytest.raises(ValueError, match=r"weight_discount: expected a number in \(0, 1\], got 2.0"):
        check_discount(2, name="weight_discount")


def test_check_covariance_and_mean_default_to_zeros_and_name_the_argument():
    np.testing.assert_array_equal(check_covariance(None, 2, name="noise_cov"), np.zeros((2, 2)))
    np.testing.assert_array_equal(check_covariance(np.eye(2), 2, name="noise_cov"), np.eye(2))
    with pytest.raises(ValueError, match=r"init_cov: expected shape \(2, 2\)"):
        check_covariance(np.eye(3), 2, name="init_cov")
    np.testing.assert_array_equal(check_mean(None, 3, name="init_mean"), np.zeros(3))
    np.testing.assert_array_equal(check_mean([[1.0], [2.0]], 2, name="init_mean"), [1.0, 2.0])
    with pytest.raises(ValueError, match="init_mean: expected 2 finite numbers"):
        check_mean([1.0, np.inf], 2, name="init_mean")
