"""The certificate's machinery on systems whose region is known in closed form (issue 18): the
branch and bound (``certify_search.search``) must come within a stated tolerance of the exact
level, and never above it."""

import numpy as np
import pytest
import scipy.linalg

from drake_ibvs.stability.certify_linalg import value
from drake_ibvs.stability.certify_model import StepEvaluation
from drake_ibvs.stability.certify_quadratic import stack_any
from drake_ibvs.stability.certify_search import BoxEvaluator, search

PERIOD = 0.05


class Cubic:
    """x[k+1] = x + T (-x + x^3), the Euler map of Tedrake's cubic example x' = -x + x^3. With
    V = x^2 it decreases exactly where |1 - T + T x^2| < 1: 0 < |x| < 1, so the level is 1."""

    dim = 1

    def step(self, z):
        x = z[:, 0]
        n = z.shape[0]
        x_next = x + PERIOD * (x * x * x - x)
        return StepEvaluation(stack_any([x_next], 1), np.ones(n, bool), np.full(n, ""), None)


def test_the_cubic_examples_level_is_one_to_1e_4():
    def decreases(z):
        x = z[:, 0]
        return np.abs(x + PERIOD * (x**3 - x)) < np.abs(x)

    model = Cubic()
    kappa = 1 - (1 - PERIOD) ** 2
    result = search(
        model, 1.5, evaluate=BoxEvaluator(model, kappa), float_decreases=decreases,
        time_budget_s=60.0, relative_size=1e-6, min_half_width=1e-9,
    )  # fmt: skip
    assert not result.timed_out
    assert 1.0 - 1e-4 <= result.rho < 1.0


def test_the_default_search_comes_within_5_percent_of_the_cubic_examples_level():
    # The defaults certify uses (boxes bisected to 1/64 of their distance from the goal): sound,
    # and within the boxes' relative size of the level.
    def decreases(z):
        x = z[:, 0]
        return np.abs(x + PERIOD * (x**3 - x)) < np.abs(x)

    model = Cubic()
    kappa = 1 - (1 - PERIOD) ** 2
    result = search(
        model, 2.0, evaluate=BoxEvaluator(model, kappa), float_decreases=decreases,
        time_budget_s=20.0,
    )  # fmt: skip
    assert 0.95 <= result.rho < 1.0


class ConstrainedLinear:
    """z[k+1] = A_z z in coordinates where V = |z|^2 is a Lyapunov function, defined only where
    c . z < 1 (a half-plane, as "every point in front of the camera" is for the loop). V
    decreases everywhere, so the certified level is the largest sublevel set inside the
    half-plane: exactly rho* = 1 / |c|^2."""

    def __init__(self, A_z, c):
        self.A_z, self.c, self.dim = A_z, c, len(c)

    def step(self, z):
        rows = [sum(self.A_z[i, j] * z[:, j] for j in range(self.dim)) for i in range(self.dim)]
        inside = value(sum(self.c[j] * z[:, j] for j in range(self.dim))).hi < 1.0
        reasons = np.where(inside, "", "outside the half-plane")
        return StepEvaluation(stack_any(rows, 1), inside, reasons, None)


@pytest.mark.parametrize("seed", [0, 1])
def test_a_constrained_linear_systems_level_is_the_closed_form(seed):
    rng = np.random.default_rng(seed)
    A = np.array([[0.9, 0.4, 0.0], [0.0, 0.8, 0.3], [0.0, 0.0, 0.7]])  # stable, not normal
    P = scipy.linalg.solve_discrete_lyapunov(A.T, np.eye(3))
    M = np.linalg.inv(np.linalg.cholesky(P).T)  # x = M z: V = x^T P x = |z|^2
    A_z = np.linalg.solve(M, A @ M)
    c_x = rng.normal(size=3)
    c_x *= 2.0 / np.linalg.norm(c_x)
    c = M.T @ c_x  # c_x . x = c . z
    exact = 1.0 / float(c @ c)
    kappa = float(np.linalg.eigvalsh(np.eye(3) - A_z.T @ A_z)[0])
    model = ConstrainedLinear(A_z, c)

    def decreases(z):
        z_next = z @ A_z.T
        return (z @ c < 1.0) & (np.sum(z_next**2, 1) < np.sum(z**2, 1))

    result = search(
        model, 1.5 * exact, evaluate=BoxEvaluator(model, kappa), float_decreases=decreases,
        time_budget_s=60.0, relative_size=1.0 / 256.0,
    )  # fmt: skip
    assert result.rho <= exact  # sound: never above the closed form
    assert result.rho >= 0.97 * exact  # and close: the boxes' size sets the gap
