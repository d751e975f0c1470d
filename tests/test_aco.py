"""The paper's ant colony (section 4.2.3) on standard test functions, and its contract."""

import numpy as np
import pytest

from lowg.tune import aco_minimize


def sphere(x):
    return np.sum(x**2, axis=1)


def rosenbrock(x):
    return np.sum(100 * (x[:, 1:] - x[:, :-1] ** 2) ** 2 + (1 - x[:, :-1]) ** 2, axis=1)


@pytest.mark.parametrize(("func", "bound", "dim", "n_iter", "tol"), [
    (sphere, 5.0, 6, 1000, 1e-4), (sphere, 5.0, 12, 1000, 1e-3), (sphere, 5.0, 18, 1000, 0.5),
    (rosenbrock, 2.0, 6, 1000, 0.5)])
def test_reaches_the_optimum_within_the_stated_budget(func, bound, dim, n_iter, tol):
    # 50 ants, n_iter iterations (50 050 evaluations): f at the optimum is 0. Stated
    # tolerances as measured over seeds 0..2 (docs/tune.md; Rosenbrock 12 and 18 do not
    # reach it at this budget and are benchmarked, not tested).
    for seed in range(3):
        r = aco_minimize(func, [(-bound, bound)] * dim, n_iter=n_iter, vectorized=True,
                         rng=seed)
        assert r.fun < tol, (seed, r.fun)
        assert r.nfev == 50 * (n_iter + 1)
        assert r.fun == pytest.approx(float(func(r.x[None, :])[0]))


def test_history_is_monotone_and_the_target_stops_the_search():
    r = aco_minimize(sphere, [(-5, 5)] * 4, n_iter=300, vectorized=True, rng=1)
    assert np.all(np.diff(r.history) <= 0)
    assert r.nit == 300
    stopped = aco_minimize(sphere, [(-5, 5)] * 4, n_iter=300, vectorized=True, rng=1,
                           target=0.5)
    assert stopped.success
    assert stopped.fun <= 0.5
    assert stopped.nit < 300
    assert stopped.nfev == 50 * (stopped.nit + 1)


def test_same_seed_same_result_point_and_batch_calls_agree():
    a = aco_minimize(sphere, [(-5, 5)] * 3, n_iter=20, vectorized=True, rng=7)
    b = aco_minimize(sphere, [(-5, 5)] * 3, n_iter=20, vectorized=True, rng=7)
    c = aco_minimize(lambda x: float(np.sum(x**2)), [(-5, 5)] * 3, n_iter=20, rng=7)
    other = aco_minimize(sphere, [(-5, 5)] * 3, n_iter=20, vectorized=True, rng=8)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_allclose(a.x, c.x, rtol=1e-12)
    assert not np.array_equal(a.x, other.x)


def test_points_stay_in_the_box_and_x0_is_used():
    seen = []

    def f(x):
        seen.append(x.copy())
        return sphere(x - 3.0)

    r = aco_minimize(f, [(1.0, 2.0), (-1.0, 4.0)], n_iter=30, vectorized=True, rng=0,
                     x0=np.array([2.0, 3.0]))
    pts = np.vstack(seen)
    assert pts[:, 0].min() >= 1.0
    assert pts[:, 0].max() <= 2.0
    assert pts[:, 1].min() >= -1.0
    assert pts[:, 1].max() <= 4.0
    np.testing.assert_array_equal(seen[0][0], [2.0, 3.0])
    assert r.x[0] == pytest.approx(2.0, abs=0.01)
    assert r.x[1] == pytest.approx(3.0, abs=0.05)


def test_failed_evaluations_never_win():
    def f(x):
        v = sphere(x)
        v[x[:, 0] < 0] = np.nan
        return v

    r = aco_minimize(f, [(-5, 5)] * 2, n_iter=50, vectorized=True, rng=0)
    assert np.isfinite(r.fun)
    assert r.x[0] >= 0


def test_bad_bounds_are_clear_errors():
    with pytest.raises(ValueError, match="lower < upper"):
        aco_minimize(sphere, [(1, 1)], vectorized=True)
