"""Paper 002's shared control: SSC products against geodesic midpoints and the flat limit, the HSC
gain against SciPy's DARE and matrix exponential, the variant Gaussian switching assistance off,
and the arbiter shapes under jit."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
from scipy.spatial.transform import Rotation

from jaxtele.core import manifold as mf
from jaxtele.methods import shared_control as sc
from jaxtele.methods.predictors import Belief

S3, R3S3 = mf.S3, mf.R3S3


def _quat(rng):
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


@pytest.fixture(scope="module")
def skill():
    """One skill Gaussian near the cap (orientation correlated with position) plus the variant."""
    rng = np.random.default_rng(0)
    mean = np.concatenate([[0.1, 0.0, 0.05], _quat(rng)])
    L = rng.normal(size=(6, 6)) * 0.03
    cov = L @ L.T + np.diag([4e-4] * 3 + [1e-4] * 3)
    gmm = mf.GMM(np.ones(1), mean[None], cov[None])
    return mean, cov, sc.add_variant(gmm)


def test_operator_cov_structures():
    np.testing.assert_allclose(sc.operator_cov(0.3), 0.3 * np.eye(3))
    np.testing.assert_allclose(sc.operator_cov(sc.PAPER_SIGMA_H), np.diag([0.5, 0.5, 0.001]))
    full = np.array([[0.5, 0.1, 0.0], [0.1, 0.4, 0.0], [0.0, 0.0, 0.2]])
    np.testing.assert_allclose(sc.operator_cov(full), full)
    for bad in (-1.0, [1.0, 0.0, 1.0], np.ones((3, 3)), np.ones(4)):
        with pytest.raises(ValueError, match="sigma"):
            sc.operator_cov(bad)


def test_ssc_equal_covariances_give_the_geodesic_midpoint_and_limits():
    rng = np.random.default_rng(1)
    q_a, q_h = _quat(rng), _quat(rng)
    cov = 0.2 * np.eye(3)
    q, c, it = sc.ssc(q_a, cov, q_h, cov)
    mid = mf.exp(S3, q_a, 0.5 * mf.log(S3, q_a, q_h))
    np.testing.assert_allclose(abs(float(np.asarray(q) @ np.asarray(mid))), 1.0, atol=1e-12)
    np.testing.assert_allclose(c, cov / 2, atol=1e-10)
    # a confident operator keeps the command, a confident automation takes over
    q, _, _ = sc.ssc(q_a, cov, q_h, 1e-8 * np.eye(3))
    assert float(mf.distance(S3, q, q_h)) < 1e-6
    q, _, _ = sc.ssc(q_a, 1e-8 * np.eye(3), q_h, cov)
    assert float(mf.distance(S3, q, q_a)) < 1e-6


def test_ssc_diagonal_sigma_h_splits_the_axes_as_in_fig3():
    """Sigma_H = diag(big, big, small): the operator keeps the z rotation, the automation sets x, y.
    The product is the point where the transported precisions balance,
    Lambda_A|| Log_q(mu_A) + Lambda_H|| Log_q(mu_H) = 0 (the fixed point of Table I's product)."""
    rng = np.random.default_rng(2)
    q_a = _quat(rng)
    v = np.array([0.02, -0.03, 0.04])
    q_h = mf.exp(S3, q_a, v)
    cov_a = 0.01 * np.eye(3)
    cov_h = sc.operator_cov([0.5, 0.5, 0.001])
    q, c, _ = sc.ssc(q_a, cov_a, q_h, cov_h)
    lam_a, lam_h = np.linalg.inv(cov_a), np.linalg.inv(np.asarray(cov_h))
    Ta, Th = (np.asarray(mf.transport_matrix(S3, m, q)) for m in (q_a, q_h))
    la, lh = Ta @ lam_a @ Ta.T, Th @ lam_h @ Th.T
    balance = la @ np.asarray(mf.log(S3, q, q_a)) + lh @ np.asarray(mf.log(S3, q, q_h))
    np.testing.assert_allclose(balance, 0.0, atol=1e-9)
    np.testing.assert_allclose(c, np.linalg.inv(la + lh), atol=1e-10)
    assert abs(float(mf.log(S3, q_a, q)[2]) - v[2]) < 0.1 * v[2]
    assert np.all(np.abs(np.asarray(mf.log(S3, q_a, q))[:2]) < 0.1 * np.abs(v[:2]))
    alpha = float(sc.ssc_alpha(q, c, q_h, cov_h))
    np.testing.assert_allclose(alpha, 1 - np.trace(np.linalg.solve(la + lh, lh)) / 3, atol=1e-10)


def _np_zoh(M, C, dt):
    d = M.shape[0]
    mi = np.linalg.inv(M)
    ac = np.block([[np.zeros((d, d)), np.eye(d)], [np.zeros((d, d)), -mi @ C]])
    bc = np.vstack([np.zeros((d, d)), mi])
    e = scipy.linalg.expm(np.block([[ac, bc], [np.zeros((d, 3 * d))]]) * dt)
    return e[: 2 * d, : 2 * d], e[: 2 * d, 2 * d :]


def test_hsc_gain_matches_scipy_dare():
    rng = np.random.default_rng(3)
    inertia, damping, dt = np.array([0.02, 0.03, 0.01]), 0.2 * np.eye(3), 0.02
    A, B = sc.hsc_system(inertia, damping, dt)
    A_ref, B_ref = _np_zoh(np.diag(inertia), damping, dt)
    np.testing.assert_allclose(A, A_ref, atol=1e-12)
    np.testing.assert_allclose(B, B_ref, atol=1e-12)
    L = rng.normal(size=(3, 3)) * 0.05
    cov_a = L @ L.T + 1e-3 * np.eye(3)
    R = np.diag(sc.PAPER_R_H)
    K = np.asarray(sc.hsc_gain(cov_a, sc.PAPER_R_H, A, B))
    Q = np.zeros((6, 6))
    Q[:3, :3] = np.linalg.inv(cov_a)
    P = scipy.linalg.solve_discrete_are(A_ref, B_ref, Q, R)
    K_ref = np.linalg.solve(R + B_ref.T @ P @ B_ref, B_ref.T @ P @ A_ref)
    np.testing.assert_allclose(K, K_ref, rtol=1e-7, atol=1e-10)
    # eq 14's feedback pulls the interface towards mu_A, and a higher R_H (a more confident
    # operator) gives a softer assistance
    q_a = _quat(rng)
    e = np.array([0.05, -0.02, 0.03])
    u = np.asarray(sc.hsc_torque(K, q_a, mf.exp(S3, q_a, e)))
    assert u @ e < 0
    K_soft = np.asarray(sc.hsc_gain(cov_a, 10 * R, A, B))
    assert np.linalg.norm(K_soft[:, :3]) < np.linalg.norm(K[:, :3])


def test_isotropic_hsc_gain_equals_the_full_dare():
    """hsc_gain_isotropic (three 2-state Riccati problems) against scipy's 6 x 6 DARE, and refusals."""
    rng = np.random.default_rng(4)
    inertia, damping, dt = 0.05, 0.5, 0.02
    A, B = sc.hsc_system(inertia, damping, dt)
    A_ref, B_ref = _np_zoh(inertia * np.eye(3), damping * np.eye(3), dt)
    for scale, r in ((0.05, sc.PAPER_R_H), (0.005, (1.0, 30.0, 400.0))):
        L = rng.normal(size=(3, 3)) * scale
        cov_a = L @ L.T + 1e-5 * np.eye(3)
        R = np.diag(r)
        Q = np.zeros((6, 6))
        Q[:3, :3] = np.linalg.inv(cov_a)
        P = scipy.linalg.solve_discrete_are(A_ref, B_ref, Q, R)
        K_ref = np.linalg.solve(R + B_ref.T @ P @ B_ref, B_ref.T @ P @ A_ref)
        K = np.asarray(sc.hsc_gain_isotropic(cov_a, np.asarray(r), A, B))
        np.testing.assert_allclose(K, K_ref, rtol=1e-7, atol=1e-9 * np.abs(K_ref).max())
    A2, B2 = sc.hsc_system(np.array([0.02, 0.03, 0.01]), 0.2, dt)
    with pytest.raises(ValueError, match="isotropic"):
        sc.hsc_gain_isotropic(cov_a, np.asarray(sc.PAPER_R_H), A2, B2)
    with pytest.raises(ValueError, match="r_h"):
        sc.hsc_gain_isotropic(cov_a, np.array([1.0, -1.0, 1.0]), A, B)


def test_interface_and_control_costs_are_refused_naming_the_argument():
    """hsc_system's inertia (positive, SPD when full) and damping (non-negative), hsc_gain's R_H
    (positive, SPD when full), in each of their forms."""
    for bad in (0.0, -0.05, [0.05, 0.0, 0.05], np.diag([1.0, -1.0, 1.0])):
        with pytest.raises(ValueError, match="inertia"):
            sc.hsc_system(bad, 0.5, 0.02)
    for bad in (-0.1, [0.5, -0.5, 0.5]):
        with pytest.raises(ValueError, match="damping: expected non-negative values"):
            sc.hsc_system(0.05, bad, 0.02)
    A, B = sc.hsc_system(0.05, 0.0, 0.02)  # no damping is an interface too
    np.testing.assert_allclose(A[:3, 3:], 0.02 * np.eye(3), rtol=1e-12)
    for bad in (0.0, [75.0, 0.0, 150.0], -np.eye(3)):
        with pytest.raises(ValueError, match="r_h"):
            sc.hsc_gain(0.01 * np.eye(3), bad, A, B)


def test_isotropic_gain_converges_by_default_over_the_interfaces_ranges():
    """The loop's gain (hsc_gain_isotropic's default doubling steps) against scipy's DARE at the
    corners of the master's inertia / damping ranges (``recipes.collimator.OUR_VALUES``) and from a
    confident to the variant's wide Sigma_A; 12 steps are not enough at the well damped corner."""
    r = np.asarray(sc.PAPER_R_H)
    worst12 = 0.0
    for inertia in (0.025, 0.1):
        for damping in (0.25, 1.0):
            A, B = sc.hsc_system(inertia, damping, 0.02)
            A_ref, B_ref = _np_zoh(inertia * np.eye(3), damping * np.eye(3), 0.02)
            for s in (1e-3, 1.0, 10.0, 20.0):
                Q = np.zeros((6, 6))
                Q[:3, :3] = np.eye(3) / s
                P = scipy.linalg.solve_discrete_are(A_ref, B_ref, Q, np.diag(r))
                K_ref = np.linalg.solve(np.diag(r) + B_ref.T @ P @ B_ref, B_ref.T @ P @ A_ref)
                scale = np.abs(K_ref).max()
                K = np.asarray(sc.hsc_gain_isotropic(s * np.eye(3), r, A, B))
                np.testing.assert_allclose(K / scale, K_ref / scale, atol=1e-8, err_msg=f"{inertia} {damping} {s}")
                K12 = np.asarray(sc.hsc_gain_isotropic(s * np.eye(3), r, A, B, n_iter=12))
                worst12 = max(worst12, np.abs(K12 - K_ref).max() / scale)
    assert worst12 > 0.01


def test_smooth_isotropic_gain_differentiates_through_repeated_eigenvalues():
    """hsc_gain_isotropic(smooth=True): the same K (the scipy DARE reference), and its derivative in
    R_H and Sigma_A equal to central differences of the scipy reference, also at the variant's 10 I
    with R_H = diag(75, 75, 150) (tied eigenvalues), where the derivative through eigh is NaN."""
    A, B = sc.hsc_system(0.05, 0.5, 0.02)
    A_ref, B_ref = _np_zoh(0.05 * np.eye(3), 0.5 * np.eye(3), 0.02)
    w = np.arange(18.0).reshape(3, 6) / 18.0

    def ref(cov_a, r):
        Q = np.zeros((6, 6))
        Q[:3, :3] = np.linalg.inv(cov_a)
        P = scipy.linalg.solve_discrete_are(A_ref, B_ref, Q, np.diag(r))
        return np.sum(w * np.linalg.solve(np.diag(r) + B_ref.T @ P @ B_ref, B_ref.T @ P @ A_ref))

    rng = np.random.default_rng(7)
    L = rng.normal(size=(3, 3)) * 0.05
    r = np.asarray(sc.PAPER_R_H)
    D = rng.normal(size=(3, 3))
    D = D + D.T
    n = 24  # doubling steps: converged also at the variant's small state cost (12 is 2.5e-4 off there)
    for cov_a in (10.0 * np.eye(3), L @ L.T + 1e-4 * np.eye(3)):
        K = sc.hsc_gain_isotropic(cov_a, r, A, B, smooth=True, n_iter=n)
        np.testing.assert_allclose(K, sc.hsc_gain_isotropic(cov_a, r, A, B, n_iter=n), rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(np.sum(w * np.asarray(K)), ref(cov_a, r), rtol=1e-8)
        f = jax.grad(
            lambda c, rr: jnp.sum(w * sc.hsc_gain_isotropic(c, rr, A, B, smooth=True, n_iter=n)), argnums=(0, 1)
        )
        g_cov, g_r = f(jnp.asarray(cov_a), jnp.asarray(r))
        for i in range(3):
            h = 1e-4 * r[i]
            e = np.eye(3)[i] * h
            assert float(g_r[i]) == pytest.approx((ref(cov_a, r + e) - ref(cov_a, r - e)) / (2 * h), rel=1e-5)
        h = 1e-6 * np.abs(cov_a).max()
        fd = (ref(cov_a + h * D, r) - ref(cov_a - h * D, r)) / (2 * h)
        assert float(jnp.sum(g_cov * D)) == pytest.approx(fd, rel=1e-4)
    plain = jax.grad(lambda rr: jnp.sum(w * sc.hsc_gain_isotropic(10.0 * jnp.eye(3), rr, A, B)))(jnp.asarray(r))
    assert np.all(np.isnan(np.asarray(plain)))  # why the loop's soft trials need smooth=True


def test_variant_turns_assistance_off_outside_the_demonstrations(skill):
    mean, cov, gmm = skill
    chex.assert_shape(gmm.weights, (2,))
    np.testing.assert_allclose(gmm.weights, [0.5, 0.5])
    near = mean[:3]
    far = mean[:3] + np.array([0.6, -0.5, 0.4])
    q_near, c_near, _ = sc.automation(gmm, near)
    q_far, c_far, _ = sc.automation(gmm, far)
    assert float(mf.distance(S3, q_near, mean[3:])) < 1e-3  # the skill's conditional, barely moved by the variant
    assert np.trace(c_far) > 100 * np.trace(c_near)
    rng = np.random.default_rng(4)
    q_h = _quat(rng)
    cov_h = sc.operator_cov(sc.PAPER_SIGMA_H)
    # SSC: near the cap the automation sets the orientation, far away the operator's passes
    q_d_near, _, _ = sc.ssc(q_near, c_near, q_h, cov_h)
    q_d_far, _, _ = sc.ssc(q_far, c_far, q_h, cov_h)
    assert float(mf.distance(S3, q_d_near, q_near)) < float(mf.distance(S3, q_d_near, q_h))
    assert float(mf.distance(S3, q_d_far, q_h)) < 0.05 * float(mf.distance(S3, q_h, q_far))
    # HSC: far away the stiffness is a small fraction of the one near the cap
    A, B = sc.hsc_system(0.02, 0.2, 0.02)
    k_near = np.linalg.norm(sc.hsc_gain(c_near, sc.PAPER_R_H, A, B)[:, :3])
    k_far = np.linalg.norm(sc.hsc_gain(c_far, sc.PAPER_R_H, A, B)[:, :3])
    assert k_far < 0.02 * k_near


def test_automation_in_a_rotated_task_frame(skill):
    _, _, gmm = skill
    rng = np.random.default_rng(5)
    frame_q, frame_p = _quat(rng), rng.normal(size=3)
    local = np.array([0.12, 0.01, 0.04])
    qv = np.concatenate([[0.0], local])
    conj = frame_q * [1, -1, -1, -1]
    world = frame_p + np.asarray(mf.quat_mul(mf.quat_mul(frame_q, qv), conj))[1:]
    q_w, c_w, _ = sc.automation_in_frame(gmm, frame_p, frame_q, world)
    q_l, c_l, _ = sc.automation(gmm, local)
    np.testing.assert_allclose(abs(float(np.asarray(q_w) @ np.asarray(mf.quat_mul(frame_q, q_l)))), 1.0, atol=1e-10)
    np.testing.assert_allclose(c_w, c_l, atol=1e-10)


def test_arbiters_under_jit(skill):
    """assistant -> SSC update and an HSC update in one jitted function (one compilation), against
    the pure functions called directly; the HSC's second update runs eagerly."""
    _, _, gmm = skill
    rng = np.random.default_rng(6)
    frame = lambda s: (jnp.zeros((1, 3)), jnp.asarray([[1.0, 0.0, 0.0, 0.0]]))
    assistant = sc.orientation_assistant(gmm, frame)
    ssc_arb = sc.ssc_arbiter()
    hsc_arb = sc.hsc_arbiter(inertia=0.02, damping=0.2, dt=0.02)
    belief = Belief(jnp.ones(1), jnp.ones(()))
    ee = jnp.asarray([0.1, 0.0, 0.05])
    q_h = jnp.asarray(_quat(rng))
    q2 = mf.exp(S3, q_h, jnp.asarray([0.01, 0.0, 0.0]))

    @jax.jit
    def run(ee, q_h):
        cmd = jnp.concatenate([ee, q_h])
        assist = assistant(None, cmd, ee)
        s_ssc, c_ssc, a_ssc = ssc_arb.update(ssc_arb.init(cmd), belief, cmd, assist, ee)
        s1, c_hsc, a_hsc = hsc_arb.update(hsc_arb.init(cmd), belief, cmd, assist, ee)
        return assist, s_ssc, c_ssc, a_ssc, s1, c_hsc, a_hsc

    assist, s_ssc, c_ssc, a_ssc, s1, c_hsc, a_hsc = run(ee, q_h)
    s2, _, _ = hsc_arb.update(s1, belief, jnp.concatenate([ee, q2]), assist, ee)
    chex.assert_shape([assist.mean, assist.cov], [(1, 4), (1, 3, 3)])
    q_a, cov_a, _ = sc.automation(gmm, ee)
    np.testing.assert_allclose(abs(float(assist.mean[0] @ q_a)), 1.0, atol=1e-10)
    np.testing.assert_allclose(assist.cov[0], cov_a, atol=1e-10)

    q_ref, _, _ = sc.ssc(q_a, cov_a, q_h, sc.operator_cov(sc.PAPER_SIGMA_H))
    np.testing.assert_allclose(c_ssc[:3], ee)
    np.testing.assert_allclose(abs(float(c_ssc[3:] @ q_ref)), 1.0, atol=1e-10)
    assert 0.0 <= float(a_ssc) <= 1.0 and int(s_ssc.n_iter) >= 1

    np.testing.assert_allclose(c_hsc, jnp.concatenate([ee, q_h]))  # HSC never blends the command
    assert float(a_hsc) == 0.0
    A, B = sc.hsc_system(0.02, 0.2, 0.02)
    K = sc.hsc_gain(cov_a, sc.PAPER_R_H, A, B)
    np.testing.assert_allclose(s1.torque, sc.hsc_torque(K, q_a, q_h), atol=1e-8)
    # second step: the velocity estimate is the step over dt, read at the new orientation
    np.testing.assert_allclose(s2.velocity, mf.transport(S3, q_h, q2, jnp.asarray([0.5, 0.0, 0.0])), atol=1e-8)


def test_fighting_counts_motion_against_the_torque():
    u = np.array([[1.0, 0, 0], [1.0, 0, 0], [0, 2.0, 0]])
    v = np.array([[-0.5, 0, 0], [0.5, 0, 0], [0, -1.0, 0]])
    work, impulse = sc.fighting(u, v, 0.1)
    np.testing.assert_allclose(work, (0.5 + 2.0) * 0.1)
    np.testing.assert_allclose(impulse, (1.0 + 2.0) * 0.1)


def test_gradients_wrt_the_operator_confidence_match_finite_differences(skill):
    """Sigma_H and R_H are tuned by gradient: the implicit derivative of the SSC product and the
    derivative of the HSC torque through the DARE against central differences (float64)."""
    _, _, gmm = skill
    rng = np.random.default_rng(7)
    ee = jnp.asarray([0.11, 0.01, 0.05])
    q_a, cov_a, _ = sc.automation(gmm, ee)
    q_h = mf.exp(S3, q_a, jnp.asarray([0.3, -0.2, 0.4]))
    target = jnp.asarray(_quat(rng))
    w = jnp.asarray([1.0, 2.0, 3.0])

    def f_ssc(sigma):
        q, c, _ = sc.ssc(q_a, cov_a, q_h, sc.operator_cov(sigma))
        return mf.log(S3, target, q) @ w + jnp.trace(c)

    A, B = sc.hsc_system(0.02, 0.2, 0.02)

    def f_hsc(r):
        return sc.hsc_torque(sc.hsc_gain(cov_a, r, A, B), q_a, q_h) @ w

    for f, x0, eps in (
        (f_ssc, jnp.asarray([0.05, 0.05, 0.001]), 1e-7),
        (f_hsc, jnp.asarray([75.0, 75.0, 150.0]), 1e-4),
    ):
        g = np.asarray(jax.jit(jax.grad(f))(x0))
        fd = [(f(x0 + eps * e) - f(x0 - eps * e)) / (2 * eps) for e in np.eye(3)]  # cached cores
        np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-8)


def test_add_variant_weights_the_variant_and_shares_the_rest_in_proportion(skill):
    mean, cov, _ = skill
    gmm = mf.GMM(np.array([0.25, 0.75]), np.stack([mean, mean]), np.stack([cov, cov]))
    for w in (0.3, 0.9):
        out = sc.add_variant(gmm, weight=w)
        np.testing.assert_allclose(out.weights, [0.25 * (1 - w), 0.75 * (1 - w), w], rtol=1e-12)
        np.testing.assert_allclose(out.means[-1], sc.identity_pose(np.float64))
        np.testing.assert_allclose(out.covs[-1], sc.PAPER_VARIANT_COV * np.eye(6))


def test_ssc_and_hsc_assist_toward_the_most_probable_of_several_goals():
    """With two goals, each arbiter uses the Gaussian of the goal the belief ranks first, whichever
    index it has (the references: the pure ssc / hsc_torque on that goal's N_A)."""
    rng = np.random.default_rng(7)
    q_h = _quat(rng)
    means = np.stack([_quat(rng), _quat(rng)])
    covs = np.stack([0.05 * np.eye(3), np.diag([0.02, 0.08, 0.04])])
    assist = mf.Gaussian(jnp.asarray(means), jnp.asarray(covs))
    cmd = jnp.concatenate([jnp.asarray([0.1, 0.0, 0.05]), jnp.asarray(q_h)])
    ssc_arb = sc.ssc_arbiter()
    hsc_arb = sc.hsc_arbiter(inertia=0.02, damping=0.2, dt=0.02)
    A, B = sc.hsc_system(0.02, 0.2, 0.02)
    for g, probs in ((1, [0.2, 0.8]), (0, [0.7, 0.3])):
        belief = Belief(jnp.asarray(probs), jnp.asarray(max(probs)))
        _, c_ssc, _ = ssc_arb.update(ssc_arb.init(cmd), belief, cmd, assist)
        q_ref, _, _ = sc.ssc(means[g], covs[g], q_h, sc.operator_cov(sc.PAPER_SIGMA_H))
        np.testing.assert_allclose(abs(float(np.asarray(c_ssc[3:]) @ np.asarray(q_ref))), 1.0, atol=1e-10)
        s1, _, _ = hsc_arb.update(hsc_arb.init(cmd), belief, cmd, assist)
        K = sc.hsc_gain(covs[g], sc.PAPER_R_H, A, B)
        np.testing.assert_allclose(s1.torque, sc.hsc_torque(K, means[g], q_h), atol=1e-8)


def _np_log_s3(base, q):
    """Log_base(q) in the S^3 coordinates of ``jaxtele.core.manifold`` (body frame, half the rotation
    vector), by scipy: rotvec(base^-1 q) / 2."""
    to = lambda x: Rotation.from_quat([x[1], x[2], x[3], x[0]])
    return 0.5 * (to(base).inv() * to(q)).as_rotvec()


class TestJitAndEager(chex.TestCase):
    """The public functions, traced under jit and run eagerly, against float64 references (scipy's
    rotations, expm and DARE, NumPy), with the docstrings' shapes."""

    @chex.variants(with_jit=True, without_jit=True)
    def test_operator_cov_ssc_and_its_alpha(self):
        cov = self.variant(sc.operator_cov)(jnp.asarray(sc.PAPER_SIGMA_H))
        chex.assert_shape(cov, (3, 3))
        np.testing.assert_array_equal(cov, np.diag(sc.PAPER_SIGMA_H))
        rng = np.random.default_rng(30)
        q_a, q_h = _quat(rng), _quat(rng)
        a, h = 0.02, 0.06
        q, c, _ = self.variant(sc.ssc)(q_a, a * np.eye(3), q_h, h * np.eye(3))
        chex.assert_shape([q, c], [(4,), (3, 3)])
        # isotropic: the point a / (a + h) of the way from mu_A to mu_H, covariance (1/a + 1/h)^-1 I
        np.testing.assert_allclose(_np_log_s3(q_a, q), a / (a + h) * _np_log_s3(q_a, q_h), atol=1e-9)
        np.testing.assert_allclose(c, np.eye(3) / (1 / a + 1 / h), rtol=1e-8, atol=1e-15)
        alpha = self.variant(sc.ssc_alpha)(q, c, q_h, h * np.eye(3))
        chex.assert_shape(alpha, ())
        assert float(alpha) == pytest.approx(h / (a + h), rel=1e-8)

    @chex.variants(with_jit=True, without_jit=True)
    def test_hsc_system_gains_torque_and_fighting(self):
        rng = np.random.default_rng(31)
        A, B = self.variant(sc.hsc_system)(0.05, 0.5, 0.02)
        chex.assert_shape([A, B], [(6, 6), (6, 3)])
        A_ref, B_ref = _np_zoh(0.05 * np.eye(3), 0.5 * np.eye(3), 0.02)
        np.testing.assert_allclose(A, A_ref, atol=1e-12)
        np.testing.assert_allclose(B, B_ref, atol=1e-12)
        L = rng.normal(size=(3, 3)) * 0.05
        cov_a = L @ L.T + 1e-3 * np.eye(3)
        R = np.diag(sc.PAPER_R_H)
        Q = np.zeros((6, 6))
        Q[:3, :3] = np.linalg.inv(cov_a)
        P = scipy.linalg.solve_discrete_are(A_ref, B_ref, Q, R)
        K_ref = np.linalg.solve(R + B_ref.T @ P @ B_ref, B_ref.T @ P @ A_ref)
        K = self.variant(sc.hsc_gain)(cov_a, np.asarray(sc.PAPER_R_H), A, B)
        chex.assert_shape(K, (3, 6))
        np.testing.assert_allclose(K, K_ref, rtol=1e-7, atol=1e-10)
        iso = self.variant(lambda c, r, a, b: sc.hsc_gain_isotropic(c, r, a, b, n_iter=24))
        np.testing.assert_allclose(iso(cov_a, np.asarray(sc.PAPER_R_H), A, B), K_ref, rtol=1e-7, atol=1e-10)
        q_a, w = _quat(rng), rng.normal(size=3)
        q_s = np.asarray(mf.exp(S3, q_a, np.array([0.03, -0.02, 0.05])))
        u = self.variant(sc.hsc_torque)(K_ref, q_a, q_s, w)
        chex.assert_shape(u, (3,))
        np.testing.assert_allclose(u, -K_ref @ np.r_[-_np_log_s3(q_s, q_a), w], rtol=1e-9, atol=1e-12)
        tau, vel = rng.normal(size=(20, 3)), rng.normal(size=(20, 3))
        work, impulse = self.variant(sc.fighting)(tau, vel, 0.02)
        chex.assert_shape([work, impulse], [(), ()])
        against = np.sum(tau * vel, axis=1) < 0
        assert float(work) == pytest.approx(-0.02 * np.sum(tau[against] * vel[against]), rel=1e-12)
        assert float(impulse) == pytest.approx(0.02 * np.linalg.norm(tau[against], axis=1).sum(), rel=1e-12)

    @chex.variants(with_jit=True, without_jit=True)
    def test_variant_and_the_automation_in_a_frame(self):
        rng = np.random.default_rng(32)
        mean = np.concatenate([[0.1, 0.0, 0.05], _quat(rng)])
        gmm = mf.GMM(np.ones(1), mean[None], (1e-3 * np.eye(6))[None])
        np.testing.assert_array_equal(sc.identity_pose(jnp.float64), [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
        model = self.variant(sc.add_variant)(gmm, mean, 10.0, 0.3)  # the variant on the skill's mean
        chex.assert_shape([model.weights, model.means, model.covs], [(2,), (2, 7), (2, 6, 6)])
        np.testing.assert_allclose(model.weights, [0.7, 0.3], rtol=1e-15)
        np.testing.assert_array_equal(model.covs[1], 10.0 * np.eye(6))
        # at the shared mean's position: the shared orientation, the covariances mixed by the
        # responsibilities of the position marginals N(0; s I_3) = (2 pi s)^-3/2
        dens = np.array([0.7 * (2 * np.pi * 1e-3) ** -1.5, 0.3 * (2 * np.pi * 10.0) ** -1.5])
        h = dens / dens.sum()
        c_ref = (h[0] * 1e-3 + h[1] * 10.0) * np.eye(3)
        # the frame moves the position in and the orientation out
        frame_q, frame_p = _quat(rng), rng.normal(size=3)
        to = Rotation.from_quat([frame_q[1], frame_q[2], frame_q[3], frame_q[0]])
        q_w, c_w, _ = self.variant(sc.automation_in_frame)(model, frame_p, frame_q, frame_p + to.apply(mean[:3]))
        chex.assert_shape([q_w, c_w], [(4,), (3, 3)])
        q_ref = np.asarray(mf.quat_mul(frame_q, mean[3:]))
        assert abs(float(np.asarray(q_w) @ q_ref)) == pytest.approx(1.0, abs=1e-9)
        q_l, c_l, _ = self.variant(sc.automation)(model, mean[:3])
        np.testing.assert_allclose(c_w, c_l, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(c_l, c_ref, rtol=1e-9, atol=1e-15)
        assert abs(float(np.asarray(q_l) @ mean[3:])) == pytest.approx(1.0, abs=1e-12)
