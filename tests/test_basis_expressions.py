"""Basis functions: named sets against numpy, and the safe evaluator's refusals."""

import numpy as np
import pytest

from adaptive_ies.models.basis import expression_basis, named_basis
from adaptive_ies.exceptions import BasisExpressionError, ValidationError

X = np.array([[0.3, -1.2], [2.0, 0.5], [-0.7, 0.0]])


def test_named_sets_match_numpy():
    np.testing.assert_allclose(named_basis("sin", 2)(X), np.sin(X))
    np.testing.assert_allclose(named_basis("cos", 2)(X), np.cos(X))
    np.testing.assert_allclose(named_basis("identity", 2)(X), X)
    np.testing.assert_allclose(named_basis("constant", 2)(X), np.ones((3, 1)))
    poly = named_basis("polynomial", 2, degree=2)(X)
    want = np.column_stack([X[:, 0], X[:, 1], X[:, 0] ** 2, X[:, 0] * X[:, 1], X[:, 1] ** 2])
    np.testing.assert_allclose(poly, want)
    c = np.array([[0.0, 0.0], [1.0, -1.0]])
    rbf = named_basis("rbf", 2, centers=c, width=0.5)(X)
    want = np.exp(-((X[:, None, :] - c[None]) ** 2).sum(-1) / (2 * 0.25))
    np.testing.assert_allclose(rbf, want)


def test_expressions_evaluate_like_numpy():
    b = expression_basis(["sin(x0) * x1", "exp(-t / 10) + x1**2", "abs(x0) - pi"], 2)
    got = b(X, 3.0)
    want = np.column_stack([np.sin(X[:, 0]) * X[:, 1], np.exp(-0.3) + X[:, 1] ** 2, np.abs(X[:, 0]) - np.pi])
    np.testing.assert_allclose(got, want)


@pytest.mark.parametrize(
    "text, why",
    [
        ("().__class__", "double-underscore"),
        ("__import__('os').system('ls')", "double-underscore"),
        ("open('/etc/passwd')", "not allowed"),
        ("os.system('ls')", "not allowed"),
        ("x0.real", "Attribute"),
        ("lambda: 1", "Lambda"),
        ("[x0 for x0 in range(3)]", "ListComp"),
        ("eval('1')", "not allowed"),
        ("x0[0]", "Subscript"),
        ("'abc'", "numeric constants"),
        ("x7", "does not exist"),
        ("sin(x0", "cannot parse"),
        ("y + 1", "unknown name"),
        ("sin(x=x0)", "keyword"),
    ],
)
def test_safe_evaluator_refuses(text, why):
    with pytest.raises(BasisExpressionError, match=why):
        expression_basis([text], 2)


def test_non_finite_value_is_an_error_not_nan():
    b = expression_basis(["log(x0)"], 1)
    with pytest.raises(BasisExpressionError, match="not finite"):
        b(np.array([[-1.0]]))


def test_unknown_basis_name_and_wrong_state_size():
    with pytest.raises(ValidationError, match="unknown basis"):
        named_basis("wavelet", 2)
    with pytest.raises(ValidationError, match="expects states with 2"):
        named_basis("sin", 2)(np.zeros((4, 3)))


def test_products_of_states_and_their_absolute_values_are_compiled_and_equal_numpy():
    """The wing rock's and the polynomial basis's features run in the compiled equations
    (plan kind MONOMIAL), with numpy's values; anything else stays EXTERNAL (evaluated in Python)."""
    from adaptive_ies.simulation.equations import EXTERNAL, MONOMIAL, features
    from adaptive_ies.simulation.loop import basis_plan

    rng = np.random.default_rng(7)
    x = rng.normal(size=(20, 3)) * 2
    compiled = ["abs(x0)*x1", "abs(x1) * x1", "x0**3", "x2*x0", "abs(x2)", "x0*x1*x2", "abs(x1)**2"]
    want = np.column_stack([np.abs(x[:, 0]) * x[:, 1], np.abs(x[:, 1]) * x[:, 1], x[:, 0] ** 3, x[:, 2] * x[:, 0],
                            np.abs(x[:, 2]), x[:, 0] * x[:, 1] * x[:, 2], np.abs(x[:, 1]) ** 2])
    for b in (expression_basis(compiled, 3), named_basis("polynomial", 3, degree=3)):
        plan = basis_plan(b)
        assert np.all(plan[:, 0] > 0) and MONOMIAL in plan[:, 0]
        got = np.empty((x.shape[0], b.size))
        for i in range(x.shape[0]):
            features(plan, x[i], 0, got[i], 0)
        np.testing.assert_allclose(got, b(x), rtol=1e-15, atol=0)
        if b.size == len(compiled):
            np.testing.assert_allclose(got, want, rtol=1e-15, atol=0)
    # more than three factors, other functions, t, out-of-range states and 0th powers are left to Python
    other = expression_basis(["x0**4", "x0*x1*x2*x0", "x0*t", "sin(x0)*x1", "x0**0", "abs(x0)+x1"], 3)
    assert np.all(basis_plan(other)[:, 0] == EXTERNAL)
