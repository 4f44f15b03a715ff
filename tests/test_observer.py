"""The high-gain observer alone, fed a known trajectory (no plant, no controller)."""

import math

import numpy as np
import pytest

from vsc_robot.observer import HighGainObserver, discretize


def run_observer(eps, h, duration=1.0, model_drift=True):
    """Observer on x(t) = 0.2 cos(3t) + 0.1 sin(5t) from a zero estimate."""
    n_steps = int(round(duration / h)) + 1
    t = np.arange(n_steps) * h
    x = 0.2 * np.cos(3 * t) + 0.1 * np.sin(5 * t)
    xd = -0.6 * np.sin(3 * t) + 0.5 * np.cos(5 * t)
    xdd = -1.8 * np.cos(3 * t) - 2.5 * np.sin(5 * t)
    obs = HighGainObserver(eps, 2.0, 1.0, h, 1)
    obs.reset(np.zeros(1), np.zeros(1))
    est = np.empty((n_steps, 2))
    for k in range(n_steps):
        d_prev = np.array([xdd[k - 1] if (model_drift and k) else 0.0])
        e1_hat, e2_hat = obs.update(np.array([x[k]]), d_prev)
        est[k] = e1_hat[0], e2_hat[0]
    return t, x, xd, est


@pytest.mark.parametrize("eps", [0.02, 0.01, 0.005])
def test_converges_after_transient_and_peaks_like_one_over_eps(eps):
    t, x, xd, est = run_observer(eps, 1e-4)
    late = t >= 10 * eps * math.log(1 / eps)
    err = np.abs(est[late, 1] - xd[late])
    assert err.max() < 1e-3  # exact drift: only the discretization error is left
    peak = np.abs(est[:, 1]).max()
    # Double root at 1/eps from x(0) = 0.2: the estimate peaks near x(0)/(e eps) (order 1/eps).
    assert 0.5 < peak * eps / (0.2 / math.e) < 1.5


def test_peak_grows_like_one_over_eps_and_unknown_drift_gives_order_eps_error():
    peaks, errs = [], []
    for eps in (0.02, 0.01, 0.005):
        t, x, xd, est = run_observer(eps, 1e-4, model_drift=False)
        peaks.append(np.abs(est[:, 1]).max())
        late = t >= 10 * eps * math.log(1 / eps)
        errs.append(np.abs(est[late, 1] - xd[late]).max())
    slope_peak = np.polyfit(np.log([0.02, 0.01, 0.005]), np.log(peaks), 1)[0]
    slope_err = np.polyfit(np.log([0.02, 0.01, 0.005]), np.log(errs), 1)[0]
    assert -1.2 < slope_peak < -0.8
    assert 0.8 < slope_err < 1.2  # velocity error O(eps) when the drift is unknown


@pytest.mark.parametrize("ratio", [0.05, 0.1, 0.2])
def test_discretization_accurate_and_stable_for_large_period(ratio):
    eps = 0.01
    t_fine, _, xd, fine = run_observer(eps, eps * 0.002)
    t_c, _, xd_c, coarse = run_observer(eps, eps * ratio)
    # Same continuous observer: the coarse estimates follow the fine ones at the shared times.
    fine_at = np.interp(t_c, t_fine, fine[:, 1])
    late = t_c >= 10 * eps * math.log(1 / eps)
    assert np.abs(coarse[late, 1] - fine_at[late]).max() < 2e-3
    assert np.abs(coarse[late, 1] - xd_c[late]).max() < 3e-3
    # Exact discretization keeps the continuous poles: |lambda| = exp(-h/eps) < 1.
    lam = np.abs(np.linalg.eigvals(discretize(eps, 2.0, 1.0, eps * ratio).phi))
    np.testing.assert_allclose(lam, math.exp(-ratio), rtol=1e-6)


def test_forward_euler_would_not_be_accurate_at_ratio_point_two():
    # Guard that the test above is meaningful: Euler's poles at h/eps = 0.2 are off by far more.
    eps, h = 0.01, 0.002
    a = np.array([[-2 / eps, 1], [-1 / eps ** 2, 0]])
    euler = np.abs(np.linalg.eigvals(np.eye(2) + h * a))
    assert np.all(np.abs(euler - math.exp(-h / eps)) > 0.01)
