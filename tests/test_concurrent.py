"""Concurrent learning: the history stack's kernels against numpy, the loop's one definition of the
law (the leaves ``laws.concurrent.concurrent_rhs_at`` and ``cl_sample_at`` at the law's slots) against hand-written sums,
``np.polyfit`` and the matching conditions. The wing rock through ``simulate``, against the
documented law written again with LSODA (tests/oracle_cl.py), is in tests/test_laws_in_loop.py."""

import numpy as np
import pytest

from adaptive_ies.control import concurrent as cl
from adaptive_ies.exceptions import ValidationError
from adaptive_ies.models.linear import LinearModel
from adaptive_ies.laws.concurrent import COUNT, cl_blocks_at, cl_sample_at, concurrent_rhs_at
from adaptive_ies.simulation import equations as eq

numba = pytest.importorskip("numba")
#: concurrent learning's slots of the layout ``I`` (its declaration, through the registry); its
#: compiled functions take the first, ``SL.z``
SL = eq.LAW_SLOTS["cl"]


@pytest.fixture(params=["python", "numba"])
def k(request):
    """The kernels, plain or compiled by numba.njit unchanged."""
    names = ["sym_eigenvalues", "sym_eigh", "_min_eig_downdate", "stack_update", "stack_rank", "stack_min_singular_value",
             "stack_moments"]
    if request.param == "python":
        return {n: getattr(cl, n) for n in names}
    return {n: numba.njit(getattr(cl, n)) for n in names}


def test_jacobi_eigenvalues_match_numpy(k):
    rng = np.random.default_rng(1)
    for q in (1, 2, 6, 9):
        M = rng.normal(size=(q, q))
        M = M @ M.T
        eig = np.zeros(q)
        k["sym_eigenvalues"](M.ravel().copy(), q, np.zeros(3 * q * q), eig)
        np.testing.assert_allclose(np.sort(eig), np.linalg.eigvalsh(M), atol=1e-12 * np.abs(M).max())


def test_jacobi_eigenvectors_and_the_downdate_match_numpy(k):
    rng = np.random.default_rng(6)
    for q in (1, 3, 6):
        M = rng.normal(size=(q, 2 * q))
        M = M @ M.T
        eig, V = np.zeros(q), np.zeros(q * q)
        k["sym_eigh"](M.ravel().copy(), q, np.zeros(q * q), eig, V)
        V = V.reshape(q, q)
        np.testing.assert_allclose(M @ V, V * eig, atol=1e-11 * np.abs(M).max())
        np.testing.assert_allclose(V.T @ V, np.eye(q), atol=1e-12)
        for scale in (0.1, 1.0, 3.0):
            c = rng.normal(size=q) * scale
            c[0] = 0.0 if scale == 0.1 else c[0]  # a zero component: d itself may stay the minimum
            ref = np.linalg.eigvalsh(np.diag(eig) - np.outer(c, c))[0]
            assert k["_min_eig_downdate"](eig, c, q) == pytest.approx(ref, abs=1e-12 * np.abs(eig).max())


def _brute_best(Z, xi):
    """The best min singular value over every single-row swap (numpy SVD)."""
    vals = []
    for j in range(Z.shape[0]):
        Zj = Z.copy()
        Zj[j] = xi
        vals.append(np.linalg.svd(Zj, compute_uv=False)[-1])
    return max(vals)


def test_stack_fills_then_replaces_to_maximise_min_singular_value(k):
    rng = np.random.default_rng(2)
    q, m, size = 4, 2, 6
    Z, Y, state, last = np.zeros(size * q), np.zeros(size * m), np.zeros(2), np.zeros(q)
    G, work, eig = np.zeros(q * q), np.zeros(3 * q * q), np.zeros(q)
    codes = []
    prev_sv = 0.0
    for i in range(40):
        xi = rng.normal(size=q)
        y = rng.normal(size=m)
        before = Z.reshape(size, q).copy()
        full = int(state[0]) == size
        code = k["stack_update"](Z, Y, state, last, xi, y, 0.0, 1e-10, G, work, eig)
        codes.append(code)
        count = int(state[0])
        sv = k["stack_min_singular_value"](Z, count, q, G, work, eig)
        ref = np.linalg.svd(Z.reshape(size, q)[:count], compute_uv=False)
        assert k["stack_rank"](Z, count, q, 1e-10, G, work, eig) == np.linalg.matrix_rank(Z.reshape(size, q)[:count])
        if count >= q:
            assert sv == pytest.approx(ref[-1], rel=1e-10)
        else:
            assert sv == 0.0
        if full:
            best = _brute_best(before, xi)
            old = np.linalg.svd(before, compute_uv=False)[-1]
            if best > old:
                assert code == cl.REPLACED and sv == pytest.approx(best, rel=1e-10)
                j = int(state[1])
                np.testing.assert_array_equal(Y.reshape(size, m)[j], y)
            else:
                assert code == cl.NOT_RECORDED
                np.testing.assert_array_equal(Z.reshape(size, q), before)
            assert sv >= prev_sv - 1e-12  # the minimum singular value never falls once full
        prev_sv = sv
    assert codes[:size] == [cl.APPENDED] * size
    assert cl.REPLACED in codes


def test_novelty_threshold_and_rank_test(k):
    q, m, size = 3, 1, 5
    Z, Y, state, last = np.zeros(size * q), np.zeros(size * m), np.zeros(2), np.zeros(q)
    G, work, eig = np.zeros(q * q), np.zeros(3 * q * q), np.zeros(q)
    upd = k["stack_update"]
    a = np.array([1.0, 0.0, 0.0])
    assert upd(Z, Y, state, last, a, np.ones(1), 0.5, 1e-10, G, work, eig) == cl.APPENDED
    # too close to the last point: ||d||^2 / ||xi|| = 0.01 / 1.0 < 0.5, and no new direction
    assert upd(Z, Y, state, last, a * 1.1, np.ones(1), 0.5, 1e-10, G, work, eig) == cl.NOT_RECORDED
    # as close, but in a new direction: the rank test records it
    b = np.array([1.0, 0.05, 0.0])
    assert upd(Z, Y, state, last, b, np.ones(1), 0.5, 1e-10, G, work, eig) == cl.APPENDED
    # far enough: recorded
    assert upd(Z, Y, state, last, np.array([0.0, 0.0, 3.0]), np.ones(1), 0.5, 1e-10, G, work, eig) == cl.APPENDED
    assert int(state[0]) == 3
    assert upd(Z, Y, state, last, np.zeros(q), np.ones(1), 0.0, 1e-10, G, work, eig) == cl.NOT_RECORDED


def test_stack_moments_match_numpy(k):
    rng = np.random.default_rng(3)
    m, q, size, count = 2, 5, 8, 6
    Z, Y = rng.normal(size=(size, q)), rng.normal(size=(size, m))
    G, H = np.zeros(q * q), np.zeros(m * q)
    k["stack_moments"](Z.ravel(), Y.ravel(), count, q, G, H)
    np.testing.assert_allclose(G.reshape(q, q), Z[:count].T @ Z[:count], rtol=1e-12)
    np.testing.assert_allclose(H.reshape(m, q), Y[:count].T @ Z[:count], rtol=1e-12)


# --- the loop's one definition of the law, leaf by leaf ------------------------------------------

def _cl_run(law, n, m, p, k):
    """Layout ``I`` and work vector ``W`` of one run learning concurrently with ``law`` (a
    :class:`ConcurrentLaw`): its packed constants in its block, the history stack's storage after them."""
    I = eq.layout(n, m, p, p, k, laws={"cl": tuple(law.sizes)})
    packed = law.packed()
    o_cg = I[SL.const["scalars"]]
    assert I[eq.O_STORE] - o_cg == packed.size  # the packed constants fill the layout's block
    W = np.zeros(I[eq.W_SIZE])
    W[o_cg:I[eq.O_STORE]] = packed
    return I, W


def _law(settings, mask, n, m, k, rng):
    """The law of ``settings`` around a random nominal model and reference model."""
    nominal = LinearModel(A=rng.normal(size=(n, n)), B=rng.normal(size=(n, m)))
    return cl.resolve_concurrent(settings, mask=np.asarray(mask), A_m=rng.normal(size=(n, n)), B_m=rng.normal(size=(n, m)),
                                 d_m=rng.normal(size=n), E_m=rng.normal(size=(n, k)), nominal=nominal)


def _stack_block(I, W, i, size):
    """Block ``i`` of :func:`~adaptive_ies.laws.concurrent.cl_blocks_at` in the stack's storage (a view)."""
    at = I[SL.store] + cl_blocks_at(I, SL.z)[i]
    return W[at:at + size]


def test_concurrent_rhs_is_the_term_on_the_adapted_columns():
    """``concurrent_rhs_at`` adds -Gamma_c sum_j (Theta_a xi_j - y_j) xi_j^T (Chowdhary & Johnson)
    to the adapted columns of dTheta/dt, from the stack's moments, and leaves the fixed ones alone."""
    rng = np.random.default_rng(8)
    n, m, p, k, P, count, gain = 2, 2, 1, 0, 8, 6, 2.5
    q = m + p + n + 1 + k
    adapted = np.array([1, 2, 3, 5])
    qa = adapted.size
    law = _law(cl.ConcurrentSettings(stack_size=P, window=5, gain=gain), np.isin(np.arange(q), adapted), n, m, k, rng)
    I, W = _cl_run(law, n, m, p, k)
    Z, Y = rng.normal(size=(P, qa)), rng.normal(size=(P, m))
    cl.stack_moments(Z.ravel(), Y.ravel(), count, qa, _stack_block(I, W, 4, qa * qa), _stack_block(I, W, 5, m * qa))
    Theta = rng.normal(size=(m, q))
    o0 = 3
    out = rng.normal(size=(1, o0 + m * q))
    before = out.copy()
    concurrent_rhs_at(Theta.ravel(), 0, W, I, out, 0, o0, SL.z)
    term = sum(np.outer(Theta[:, adapted] @ Z[j] - Y[j], Z[j]) for j in range(count))  # (m, qa)
    want = before[0, o0:].reshape(m, q).copy()
    want[:, adapted] -= gain * term
    np.testing.assert_allclose(out[0, o0:].reshape(m, q), want, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(out[0, :o0], before[0, :o0])


def _offer(I, W, t, x_minus_s, xi, th):
    """Offer one sample to ``cl_sample_at`` (``s = 0``); True when the stack changed."""
    x = np.ascontiguousarray(x_minus_s, dtype=float)
    return cl_sample_at(t, x, np.zeros(x.size), 0, np.ascontiguousarray(xi, dtype=float), 0, th, 0, I, W, W,
                        I[SL.store], SL.z)


def test_cl_sample_target_is_theta_star_xi_when_B_is_B_r():
    """Under u = Theta* xi the plant with B = B_r behaves as the reference model (the matching
    conditions B_r Theta*_r = B_m, B_r Theta*_phi = -B_r theta_nl, A + B_r Theta*_x = A_m,
    D + B_r Theta*_1 = d_m, E + B_r Theta*_w = E_m). Where x - s grows at the model error
    dx/dt - (A_r x + B_r u + D_r + E_r w), ``cl_sample_at`` records at the window's centre the
    adapted columns of that sample's xi and the target Theta*_a xi_a (the fixed columns at Theta*)."""
    rng = np.random.default_rng(12)
    n, m, p, k, win = 3, 2, 1, 1, 7
    q = m + p + n + 1 + k
    A_r, B_r, D_r, E_r = rng.normal(size=(n, n)), rng.normal(size=(n, m)), rng.normal(size=n), rng.normal(size=(n, k))
    dA, dD, dE, th_nl = rng.normal(size=(m, n)), rng.normal(size=m), rng.normal(size=(m, k)), rng.normal(size=(m, p))
    A, D, E = A_r + B_r @ dA, D_r + B_r @ dD, E_r + B_r @ dE  # the true plant: matched errors
    Kr, Kx, c1, c2 = rng.normal(size=(m, m)), rng.normal(size=(m, n)), rng.normal(size=m), rng.normal(size=(m, k))
    A_m, B_m, d_m, E_m = A + B_r @ Kx, B_r @ Kr, D + B_r @ c1, E + B_r @ c2
    theta_star = np.hstack([Kr, -th_nl, Kx, c1[:, None], c2])  # columns [r, phi, x, 1, w]
    adapted = np.array([0, 2, 3, 4, 6])
    mask = np.isin(np.arange(q), adapted)
    law = cl.resolve_concurrent(cl.ConcurrentSettings(stack_size=4, window=win, polyorder=2), mask=mask, A_m=A_m,
                                B_m=B_m, d_m=d_m, E_m=E_m, nominal=LinearModel(A=A_r, B=B_r, D=D_r, E=E_r))
    I, W = _cl_run(law, n, m, p, k)
    th = np.where(mask, rng.normal(size=(m, q)), theta_star).ravel()  # the fixed columns at Theta*
    xis = rng.normal(size=(win, q))
    xis[:, m + p + n] = 1.0  # the bias column
    c = (win - 1) // 2  # the window's centre
    _r, phi, x, _bias, w = np.split(xis[c], [m, m + p, m + p + n, m + p + n + 1])
    model_error = (A - A_r) @ x + (D - D_r) + (E - E_r) @ w + B_r @ th_nl @ phi  # B = B_r: no input term
    t = 0.2 + 0.01 * np.arange(win)
    changed = [_offer(I, W, t[i], 0.3 + t[i] * model_error, xis[i], th) for i in range(win)]  # linear: exact slope
    assert changed == [False] * (win - 1) + [True]  # the window fills, then the first point is appended
    np.testing.assert_allclose(_stack_block(I, W, 11, n), model_error, rtol=1e-9)  # the derivative
    qa = adapted.size
    np.testing.assert_array_equal(_stack_block(I, W, 1, qa), xis[c, adapted])  # the centre's regressor
    np.testing.assert_allclose(_stack_block(I, W, 2, m), theta_star[:, adapted] @ xis[c, adapted], rtol=1e-9)
    assert W[I[SL.store] + COUNT] == 1


def test_cl_sample_savgol_derivative_of_a_sine_at_the_window_centre():
    """The Savitzky-Golay derivative in ``cl_sample_at`` is the slope at the window's centre of the
    least-squares quadratic over the window (numpy's polyfit): the derivative of the sample
    (window - 1) / 2 samples back, the one whose regressor is offered to the stack."""
    rng = np.random.default_rng(2)
    n, m, p, k, w, dt = 2, 1, 0, 0, 11, 0.01
    q = m + p + n + 1 + k
    I, W = _cl_run(_law(cl.ConcurrentSettings(window=w, polyorder=2), np.ones(q), n, m, k, rng), n, m, p, k)
    t = 0.2 + np.arange(40) * dt
    sig = np.column_stack([np.sin(t), np.cos(3 * t)])
    th = np.zeros(m * q)
    for i in range(len(t)):
        _offer(I, W, t[i], sig[i], [float(i), 1.0, 1.0, 1.0], th)  # r = the sample's index
        if i >= w - 1:
            c = i - (w - 1) // 2
            tw = t[i - w + 1:i + 1] - t[c]
            ref = [np.polyfit(tw, sig[i - w + 1:i + 1, j], 2)[1] for j in range(2)]
            got = _stack_block(I, W, 11, n)
            np.testing.assert_allclose(got, ref, rtol=1e-8, atol=1e-10)
            np.testing.assert_allclose(got, [np.cos(t[c]), -3 * np.sin(3 * t[c])], atol=1e-2)
            assert _stack_block(I, W, 9, 1)[0] == c  # the regressor offered is the centre sample's


def test_history_stack_class_and_settings_validate():
    st = cl.HistoryStack(3, 2, 1, record_threshold=0.0)
    for xi in ([1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [2.0, -1.0]):
        st.offer(xi, [sum(xi)])
    assert st.count == 3 and st.rank() == 2
    assert st.min_singular_value() == pytest.approx(np.linalg.svd(st.regressors, compute_uv=False)[-1])
    G, H = st.moments()
    np.testing.assert_allclose(G, st.regressors.T @ st.regressors, rtol=1e-12)
    np.testing.assert_allclose(np.array([[1.0, 1.0]]) @ G - H, 0.0, atol=1e-14)  # targets = [1, 1] . xi
    with pytest.raises(ValidationError, match="size"):
        cl.HistoryStack(0, 2, 1)
    with pytest.raises(ValidationError, match="xi"):
        st.offer([1.0, 2.0, 3.0], [0.0])
    with pytest.raises(ValidationError, match="window"):
        cl.ConcurrentSettings(window=4)
    with pytest.raises(ValidationError, match="polyorder"):
        cl.ConcurrentSettings(window=5, polyorder=5)
    with pytest.raises(ValidationError, match="record_threshold"):
        cl.ConcurrentSettings(record_threshold=-1.0)
