"""The shared least-squares machinery: robust weights, stabilised damped solves, conditioning."""
import numpy as np
import pytest

from video_animation_studio.solver import lsq


@pytest.mark.parametrize("kind", [None, "huber", "tukey"])
def test_robust_weights_are_the_irls_weights_of_robust_cost(kind):
    r = np.linspace(-7.0, 7.0, 57) + 0.01
    h = 1e-6
    derivative = (lsq.robust_cost(r + h, kind, 2.5) - lsq.robust_cost(r - h, kind, 2.5)) / (2 * h)
    np.testing.assert_allclose(lsq.robust_weights(r, kind, 2.5) * r, derivative, atol=1e-6)


def test_tukey_rejects_and_huber_bounds_large_residuals():
    r = np.array([0.0, 1.0, 3.0, 30.0])
    np.testing.assert_allclose(lsq.robust_weights(r, "tukey", 3.0), [1.0, (1 - 1 / 9) ** 2, 0.0, 0.0])
    np.testing.assert_allclose(lsq.robust_weights(r, "huber", 3.0), [1.0, 1.0, 1.0, 0.1])


def test_bad_robust_arguments_are_value_errors():
    with pytest.raises(ValueError, match="robust kind"):
        lsq.robust_weights(np.zeros(3), "cauchy", 1.0)
    with pytest.raises(ValueError, match="positive"):
        lsq.robust_weights(np.zeros(3), "tukey", 0.0)


def test_damped_solve_tends_to_gauss_newton_and_broadcasts():
    rng = np.random.default_rng(0)
    J = rng.normal(size=(4, 10, 6))
    r = rng.normal(size=(4, 10))
    A, g = lsq.normal_equations(J, r)
    h = lsq.solve_damped(A, g, np.full(4, 1e-12))
    expected = np.stack([np.linalg.lstsq(J[i], -r[i], rcond=None)[0] for i in range(4)])
    np.testing.assert_allclose(h, expected, atol=1e-9)
    single = lsq.solve_damped(A[2], g[2], 1e-12)
    np.testing.assert_allclose(single, h[2], atol=1e-12)
    # Larger lambda shortens the step (towards scaled gradient descent).
    assert np.linalg.norm(lsq.solve_damped(A[0], g[0], 10.0)) < np.linalg.norm(h[0])


def test_many_systems_are_damped_as_one_is():
    """From _MANY_SYSTEMS systems on, solve_damped eliminates on the whole batch instead of calling
    LAPACK: the same damping rule, the same steps up to roundoff; a parameter no residual sees is
    still damped (the floor), so its step stays bounded."""
    rng = np.random.default_rng(3)
    B = 40
    J = rng.normal(size=(B, 16, 6)) * np.array([1.0, 1.0, 1e3, 3e2, 3e2, 3e2])
    J[0, :, 4] = 0.0
    A, g = lsq.normal_equations(J, rng.normal(size=(B, 16)))
    lam = 10.0 ** rng.uniform(-12, 2, B)
    h = lsq.solve_damped(A, g, lam)
    one = np.stack([lsq.solve_damped(A[i], g[i], lam[i]) for i in range(B)])
    np.testing.assert_allclose(h, one, rtol=1e-7, atol=1e-12 * np.abs(one).max())
    assert np.all(np.isfinite(h[0])) and h[0, 4] == 0.0


def test_weights_enter_as_row_scaling():
    rng = np.random.default_rng(1)
    J = rng.normal(size=(8, 3))
    r = rng.normal(size=8)
    w = rng.uniform(0.0, 2.0, size=8)
    A, g = lsq.normal_equations(J, r, w)
    sw = np.sqrt(w)
    np.testing.assert_allclose(A, (J * sw[:, None]).T @ (J * sw[:, None]), atol=1e-12)
    np.testing.assert_allclose(g, (J * sw[:, None]).T @ (r * sw), atol=1e-12)


def test_prior_rows_make_an_underdetermined_problem_solvable():
    # Two equations, three unknowns: rank deficient alone, determined with a prior on one unknown.
    J = np.array([[1.0, 1.0, 0.0], [0.0, 1.0, 1.0]])
    r = np.array([-1.0, -2.0])
    A, g = lsq.normal_equations(J, r)
    assert np.isinf(lsq.scaled_condition_number(A)) or lsq.scaled_condition_number(A) > lsq.ILL_CONDITIONED
    precision = np.array([1e6, 0.0, 0.0])
    residual = np.array([-0.5, 0.0, 0.0])  # current value 0.5 below the target
    Ap, gp = lsq.add_prior(A, g, precision, residual)
    assert lsq.scaled_condition_number(Ap) < 1e8
    h = lsq.solve_damped(Ap, gp, 1e-12)
    # The prior pins the first unknown to its target; the two equations then fix the others.
    np.testing.assert_allclose(h, [0.5, 0.5, 1.5], atol=1e-5)
    # The same prior through an explicit identity Jacobian.
    Aj, gj = lsq.add_prior(A, g, precision, residual, np.eye(3))
    np.testing.assert_allclose(Aj, Ap)
    np.testing.assert_allclose(gj, gp)
    assert lsq.prior_cost(precision, residual) == pytest.approx(0.5 * 1e6 * 0.25)


def test_condition_number_ignores_units_but_sees_degeneracy():
    rng = np.random.default_rng(2)
    J = rng.normal(size=(20, 4))
    A, _ = lsq.normal_equations(J, np.zeros(20))
    scaled = np.diag([1e-3, 1.0, 1e3, 1e5])
    As, _ = lsq.normal_equations(J @ scaled, np.zeros(20))
    assert lsq.scaled_condition_number(As) == pytest.approx(lsq.scaled_condition_number(A), rel=1e-6)
    J[:, 3] = J[:, 0] + J[:, 1]
    Ad, _ = lsq.normal_equations(J, np.zeros(20))
    assert lsq.scaled_condition_number(Ad) > lsq.ILL_CONDITIONED
    assert np.isinf(lsq.scaled_condition_number(np.diag([1.0, 0.0])))


def test_lambda_schedule():
    lam = lsq.next_lambda(np.array([1e-3, 1e-3]), np.array([True, False]))
    np.testing.assert_allclose(lam, [1e-4, 1e-2])


def test_covariance_is_scaled_inverse():
    A = np.array([[4.0, 1.0], [1.0, 3.0]])
    np.testing.assert_allclose(lsq.covariance(A, 2.0) @ A, 2.0 * np.eye(2), atol=1e-12)
