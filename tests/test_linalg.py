"""The banded kernels of fptmpc.engine.linalg against dense NumPy and a plain reference."""

from __future__ import annotations

import numpy as np
import pytest

from fptmpc.engine.linalg import band_matvec


def _random_band(rng: np.random.Generator, b: int, n: int) -> np.ndarray:
    band = rng.standard_normal((b + 1, n))
    for d in range(b + 1):
        band[d, n - d:] = 0.0  # entries outside the matrix
    band[rng.random(band.shape) < 0.1] = 0.0  # exact zeros (signed zeros in products)
    return band


def _matvec_columns(band: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The column loop in plain Python floats: the order of additions band_matvec keeps."""
    n, nb = v.shape[0], band.shape[0] - 1
    out = [float(band[0, i]) * float(v[i]) for i in range(n)]
    for c in range(n):
        acc = 0.0
        for d in range(1, nb + 1):
            r = c + d
            if r >= n:
                break
            out[r] += float(band[d, c]) * float(v[c])
            acc += float(band[d, c]) * float(v[r])
        out[c] += acc
    return np.array(out)


@pytest.mark.parametrize("b", [8, 3])
@pytest.mark.parametrize("n", [1, 5, 8, 9, 10, 12, 17, 40, 301])
def test_band_matvec_is_the_dense_product_bit_for_bit_in_column_order(b, n):
    rng = np.random.default_rng(1000 * b + n)
    band = _random_band(rng, b, n)
    v = rng.standard_normal(n)
    v[rng.random(n) < 0.1] = -0.0
    out = np.full(n, np.nan)
    band_matvec(band, v, out)
    ref = _matvec_columns(band, v)
    assert np.array_equal(out, ref) and np.array_equal(np.signbit(out), np.signbit(ref))
    J = _dense(band)
    np.testing.assert_allclose(out, J @ v, rtol=1e-13, atol=1e-13 * np.abs(J).sum())


def _dense(band: np.ndarray) -> np.ndarray:
    nb, n = band.shape[0] - 1, band.shape[1]
    J = np.zeros((n, n))
    for d in range(nb + 1):
        for c in range(n - d):
            J[c + d, c] = J[c, c + d] = band[d, c]
    return J


@pytest.mark.parametrize("n", [3, 12, 40, 64, 65, 300])
def test_band_matvec2_is_two_band_matvecs_bit_for_bit(n):
    from fptmpc.engine.linalg import band_matvec2

    rng = np.random.default_rng(n)
    band = _random_band(rng, 8, n)
    a, b = rng.standard_normal(n), rng.standard_normal(n)
    ra, rb = np.empty(n), np.empty(n)
    band_matvec(band, a, ra)
    band_matvec(band, b, rb)
    oa, ob = np.full(n, np.nan), np.full(n, np.nan)
    band_matvec2(band, a, oa, b, ob)
    assert np.array_equal(oa, ra) and np.array_equal(ob, rb)
    assert np.array_equal(oa, _matvec_columns(band, a))
    assert np.array_equal(ob, _matvec_columns(band, b))


@pytest.mark.parametrize("n", [9, 12, 16, 40])
def test_band_storage_outside_the_matrix_is_never_read_into_a_result(n):
    """The band's last columns hold entries below row n (band[d, c] with c + d >= n) that
    belong to no matrix; whatever they contain (here NaN) must not reach J v."""
    from fptmpc.engine.linalg import band_matvec2

    rng = np.random.default_rng(n)
    band = _random_band(rng, 8, n)
    v, w = rng.standard_normal(n), rng.standard_normal(n)
    ref = _matvec_columns(band, v)
    for d in range(1, 9):
        band[d, n - d:] = np.nan
    out, out_w = np.empty(n), np.empty(n)
    band_matvec(band, v, out)
    assert np.array_equal(out, ref)
    band_matvec2(band, v, out, w, out_w)
    assert np.array_equal(out, ref) and np.all(np.isfinite(out_w))


def test_power_steps_continue_power_lambda_max_exactly():
    from fptmpc.engine.linalg import power_lambda_max, power_steps

    rng = np.random.default_rng(7)
    band = _random_band(rng, 8, 30)
    v1, w1 = rng.standard_normal(30), np.empty(30)
    v2, w2 = v1.copy(), np.empty(30)
    lam = power_lambda_max(band, v1, w1, 3, True)
    v2 /= _norm2(v2)  # power_lambda_max normalises its warm vector first
    assert power_steps(band, v2, w2, 3) == lam and np.array_equal(v1, v2)
    J = _dense(band)
    lam_true = np.max(np.abs(np.linalg.eigvalsh(J))) ** 2
    v = np.ones(30) / np.sqrt(30.0)
    assert power_steps(band, v, np.empty(30), 400) == pytest.approx(lam_true, rel=1e-6)


def _norm2(v: np.ndarray) -> float:
    from fptmpc.engine.linalg import norm2

    return norm2(v)
