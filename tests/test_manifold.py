"""Riemannian statistics on R^3 x S^3 against independent float64 references: SciPy rotations for
Log / Exp, the sphere's transport in R^4 written in NumPy, closed forms on flat manifolds
(jaxtele.core.gaussian) and for conditioning, symmetric samples for the Karcher mean, known clusters
for the GMM."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from jaxtele.core import gaussian
from jaxtele.core import manifold as mf

S3, R3S3 = mf.S3, mf.R3S3


def _quats(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _np_qmul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def _np_log(a, b):
    """Log_a(b) by SciPy: half the body-frame rotation vector of a^-1 b (SciPy quats are [x, y, z, w])."""
    ra, rb = Rotation.from_quat(np.roll(a, -1)), Rotation.from_quat(np.roll(b, -1))
    return (ra.inv() * rb).as_rotvec() / 2.0


def _spd(rng, d, scale=1.0):
    L = rng.normal(size=(d, d))
    return scale * (L @ L.T / d + 0.2 * np.eye(d))


_log = jax.jit(jax.vmap(lambda a, b: mf.log(S3, a, b)))
_exp = jax.jit(jax.vmap(lambda a, u: mf.exp(S3, a, u)))


# ----------------------------------------------------------------------------- Exp / Log


def _edge_cases(rng):
    """(bases, targets): random pairs, identical points, antipodal points, tiny rotations, rotations
    near pi (S^3 distance near pi/2) and the identity."""
    a = _quats(rng, 12)
    b = _quats(rng, 12)
    tiny = np.asarray(_exp(a[:3], 1e-9 * rng.normal(size=(3, 3))))
    near_pi = np.asarray(_exp(a[:2], 1.55 * np.eye(3)[:2]))
    bases = np.concatenate([a, a[:3], a[:3], a[:3], a[:2], [[1.0, 0, 0, 0]]])
    targets = np.concatenate([b, a[:3], -a[:3], tiny, near_pi, [[1.0, 0, 0, 0]]])
    return bases, targets


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_log_matches_scipy_and_exp_inverts_it(dtype):
    rng = np.random.default_rng(0)
    bases, targets = _edge_cases(rng)
    u = np.asarray(_log(bases.astype(dtype), targets.astype(dtype)))
    assert u.dtype == dtype
    ref = np.stack([_np_log(a, b) for a, b in zip(bases, targets)])
    tol = 1e-10 if dtype == np.float64 else 2e-6
    np.testing.assert_allclose(u, ref, atol=tol)
    assert np.all(np.linalg.norm(u, axis=1) <= np.pi / 2 + tol)
    back = np.asarray(_exp(bases.astype(dtype), u))
    # q and -q are one rotation: Exp(Log(q)) = +-q
    np.testing.assert_allclose(np.abs(np.sum(back * targets, axis=1)), 1.0, atol=10 * tol)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_exp_then_log_is_identity_inside_the_injectivity_radius(dtype):
    rng = np.random.default_rng(1)
    a = _quats(rng, 10).astype(dtype)
    v = rng.normal(size=(10, 3))
    v = v / np.linalg.norm(v, axis=1, keepdims=True) * rng.uniform(0, 1.5, size=(10, 1))
    v[0] = 0.0
    v[1] = 1e-9
    v = v.astype(dtype)
    back = np.asarray(_log(a, _exp(a, v)))
    np.testing.assert_allclose(back, v, atol=1e-10 if dtype == np.float64 else 3e-6)


def test_product_manifold_maps_and_distance():
    rng = np.random.default_rng(2)
    a = np.concatenate([rng.normal(size=3), _quats(rng, 1)[0]])
    b = np.concatenate([rng.normal(size=3), _quats(rng, 1)[0]])
    u = np.asarray(mf.log(R3S3, a, b))
    np.testing.assert_allclose(u[:3], b[:3] - a[:3], atol=1e-12)
    np.testing.assert_allclose(u[3:], _np_log(a[3:], b[3:]), atol=1e-10)
    np.testing.assert_allclose(mf.distance(R3S3, a, b), np.linalg.norm(u), atol=1e-12)
    back = np.asarray(mf.exp(R3S3, a, u))
    np.testing.assert_allclose(back[:3], b[:3], atol=1e-12)
    np.testing.assert_allclose(abs(back[3:] @ b[3:]), 1.0, atol=1e-12)
    # the rotation angle between the two orientations is twice the S^3 distance
    angle = (Rotation.from_quat(np.roll(a[3:], -1)).inv() * Rotation.from_quat(np.roll(b[3:], -1))).magnitude()
    np.testing.assert_allclose(2 * mf.distance(S3, a[3:], b[3:]), angle, atol=1e-10)


def test_gradients_are_finite_at_zero_rotation_and_antipodes(dtype=np.float32):
    rng = np.random.default_rng(3)
    q = _quats(rng, 1)[0].astype(dtype)

    def f_log(x):
        return jnp.sum(jnp.sin(mf.log(S3, q, x)))

    def f_dist(x):
        return mf.distance(S3, q, x)

    def f_exp(u):
        return jnp.sum(mf.exp(S3, q, u) * jnp.arange(4, dtype=u.dtype))

    g = jax.jit(jax.grad(f_log))
    for x in (q, -q):
        gx = np.asarray(g(jnp.asarray(x)))
        assert np.all(np.isfinite(gx))
    assert np.all(np.isfinite(np.asarray(jax.grad(f_dist)(jnp.asarray(q)))))
    ge = np.asarray(jax.grad(f_exp)(jnp.zeros(3, dtype)))
    assert np.all(np.isfinite(ge))
    # d/du <Exp_q(u), c> at u = 0 is the vector part of q^* c (c = [0, 1, 2, 3])
    ref = _np_qmul(q.astype(np.float64) * [1, -1, -1, -1], np.arange(4.0))[1:]
    np.testing.assert_allclose(ge, ref, atol=1e-12 if dtype == np.float64 else 1e-5)


def test_log_gradient_matches_finite_differences():
    rng = np.random.default_rng(4)
    a, b = _quats(rng, 2)
    w = rng.normal(size=3)
    f = lambda x: jnp.dot(mf.log(S3, a, x), w)
    g = np.asarray(jax.grad(f)(jnp.asarray(b)))
    eps = 1e-6
    fd = np.array([(f(b + eps * e) - f(b - eps * e)) / (2 * eps) for e in np.eye(4)])
    np.testing.assert_allclose(g, fd, atol=1e-6)


# ----------------------------------------------------------------------------- transport


def _np_transport(a, b, v):
    """The sphere's transport in R^4 along the minimising geodesic, with tangent coordinates in the
    bases {a i, a j, a k} and {b i, b j, b k}."""
    if a @ b < 0:
        b = -b
    V = _np_qmul(a, np.concatenate([[0.0], v]))
    W = V - (V @ b) / (1.0 + a @ b) * (a + b)
    return _np_qmul(b * [1, -1, -1, -1], W)[1:]


def test_transport_matches_the_ambient_sphere_and_keeps_inner_products():
    rng = np.random.default_rng(5)
    a, b = _quats(rng, 2)
    v, w = rng.normal(size=(2, 3))
    tv = np.asarray(mf.transport(S3, a, b, v))
    np.testing.assert_allclose(tv, _np_transport(a, b, v), atol=1e-12)
    np.testing.assert_allclose(np.asarray(mf.transport(S3, a, -b, v)), tv, atol=1e-12)
    A = np.asarray(mf.transport_matrix(R3S3, np.concatenate([v, a]), np.concatenate([w, b])))
    np.testing.assert_allclose(A.T @ A, np.eye(6), atol=1e-12)
    x, y = rng.normal(size=(2, 6))
    np.testing.assert_allclose((A @ x) @ (A @ y), x @ y, atol=1e-12)
    # the geodesic's own velocity is transported to minus the reverse one
    np.testing.assert_allclose(
        np.asarray(mf.transport(S3, a, b, mf.log(S3, a, b))), -np.asarray(mf.log(S3, b, a)), atol=1e-12
    )
    np.testing.assert_allclose(np.asarray(mf.transport(S3, a, a, v)), v, atol=1e-12)


# ----------------------------------------------------------------------------- Gaussians


def test_logpdf_is_the_tangent_gaussian():
    rng = np.random.default_rng(6)
    mu = np.concatenate([rng.normal(size=3), _quats(rng, 1)[0]])
    x = np.concatenate([rng.normal(size=3), _quats(rng, 1)[0]])
    cov = _spd(rng, 6)
    u = np.concatenate([x[:3] - mu[:3], _np_log(mu[3:], x[3:])])
    from scipy import stats

    ref = stats.multivariate_normal(np.zeros(6), cov).logpdf(u)
    np.testing.assert_allclose(mf.logpdf(R3S3, x, mu, cov), ref, atol=1e-10)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_karcher_mean_of_symmetric_samples_is_the_centre(dtype):
    rng = np.random.default_rng(7)
    centre = _quats(rng, 1)[0]
    v = rng.normal(size=(5, 3)) * 0.4
    pts = np.array(_exp(np.repeat(centre[None], 10, 0), np.concatenate([v, -v])))
    pts[::2] *= -1  # either representative of a rotation
    m, cov, it = mf.mean(S3, pts.astype(dtype), init=pts[3].astype(dtype))
    assert 1 <= int(it) < 50
    np.testing.assert_allclose(
        abs(float(np.asarray(m, np.float64) @ centre)), 1.0, atol=1e-12 if dtype == np.float64 else 1e-6
    )
    assert m[0] >= 0
    u = np.stack([_np_log(centre, p) for p in pts])
    np.testing.assert_allclose(cov, u.T @ u / 10, atol=1e-10 if dtype == np.float64 else 1e-6)


def test_mean_on_a_flat_manifold_is_the_weighted_average_and_its_gradient():
    rng = np.random.default_rng(8)
    x = rng.normal(size=(6, 2))
    w = rng.uniform(0.5, 2, size=6)
    m, cov, it = mf.mean(mf.euclidean(2), x, w)
    ref_m, ref_c = gaussian.weighted_mean_cov(x, w)
    np.testing.assert_allclose(m, ref_m, atol=1e-12)
    np.testing.assert_allclose(cov, ref_c, atol=1e-12)
    assert int(it) <= 2
    g = jax.grad(lambda xx: mf.mean(mf.euclidean(2), xx, w)[0][0])(jnp.asarray(x))
    np.testing.assert_allclose(g[:, 0], w / w.sum(), atol=1e-12)
    np.testing.assert_allclose(g[:, 1], 0.0, atol=1e-12)


def test_karcher_mean_gradient_is_the_implicit_one():
    rng = np.random.default_rng(15)
    centre = _quats(rng, 1)[0]
    pts = np.asarray(_exp(np.repeat(centre[None], 5, 0), rng.normal(size=(5, 3)) * 0.3))
    f = lambda p: mf.mean(S3, p)[0] @ jnp.arange(4.0)
    g = np.asarray(jax.jit(jax.grad(f))(jnp.asarray(pts)))
    eps = 1e-6
    steps = eps * np.eye(pts.size).reshape(-1, *pts.shape)
    vals = jax.jit(jax.vmap(f))(jnp.asarray(np.concatenate([pts + steps, pts - steps])))
    fd = ((vals[: pts.size] - vals[pts.size :]) / (2 * eps)).reshape(pts.shape)
    np.testing.assert_allclose(g, fd, atol=1e-8)


def test_product_flat_equals_gaussian_product_and_equal_covariances_give_the_midpoint():
    rng = np.random.default_rng(9)
    means = rng.normal(size=(3, 4))
    covs = np.stack([_spd(rng, 4) for _ in range(3)])
    m, c, it = mf.product(mf.Manifold((2, 2)), means, covs)
    rm, rc = gaussian.product(means, covs)
    np.testing.assert_allclose(m, rm, atol=1e-10)
    np.testing.assert_allclose(c, rc, atol=1e-10)
    # S^3: two Gaussians with the same covariance meet at the geodesic midpoint
    a, b = _quats(rng, 2)
    cov = 0.1 * np.eye(3)
    m, c, it = mf.product(S3, np.stack([a, -b]), np.stack([cov, cov]))
    mid = np.asarray(mf.exp(S3, a, 0.5 * np.asarray(mf.log(S3, a, b))))
    np.testing.assert_allclose(abs(np.asarray(m) @ mid), 1.0, atol=1e-12)
    np.testing.assert_allclose(c, cov / 2, atol=1e-10)
    assert 1 <= int(it) < 50


def test_condition_flat_equals_gaussian_condition_and_closed_form_on_r3s3():
    rng = np.random.default_rng(10)
    mean = rng.normal(size=5)
    cov = _spd(rng, 5)
    x_in = rng.normal(size=2)
    m, c, _ = mf.condition(mf.Manifold((3, 2)), mean, cov, x_in, (1,), (0,))
    rm, rc = gaussian.condition(mean, cov, x_in, (3, 4), (0, 1, 2))
    np.testing.assert_allclose(m, rm, atol=1e-10)
    np.testing.assert_allclose(c, rc, atol=1e-10)
    # R^3 x S^3, orientation given position: mu_q moved by Exp_{mu_q}(S_qx S_xx^-1 (x - mu_x)),
    # covariance the Schur complement transported to the result
    mean = np.concatenate([rng.normal(size=3), _quats(rng, 1)[0]])
    cov = _spd(rng, 6, 0.05)
    x = mean[:3] + 0.2 * rng.normal(size=3)
    q, cq, it = mf.condition(R3S3, mean, cov, x, (0,), (1,))
    s_qx, s_xx = cov[3:, :3], cov[:3, :3]
    ref_q = np.asarray(mf.exp(S3, mean[3:], s_qx @ np.linalg.solve(s_xx, x - mean[:3])))
    np.testing.assert_allclose(abs(np.asarray(q) @ ref_q), 1.0, atol=1e-12)
    A = np.asarray(mf.transport_matrix(S3, mean[3:], ref_q))
    schur = cov[3:, 3:] - s_qx @ np.linalg.solve(s_xx, s_qx.T)
    np.testing.assert_allclose(cq, A @ schur @ A.T, atol=1e-10)
    assert 1 <= int(it) < 50


def test_gmr_flat_equals_gaussian_gmr():
    rng = np.random.default_rng(11)
    w = rng.dirichlet(np.ones(3))
    means = rng.normal(size=(3, 4))
    covs = np.stack([_spd(rng, 4) for _ in range(3)])
    x_in = rng.normal(size=1)
    m, c, it = mf.gmr(mf.Manifold((1, 3)), w, means, covs, x_in, (0,), (1,))
    rm, rc = gaussian.gmr(w, means, covs, x_in, (0,), (1, 2, 3))
    np.testing.assert_allclose(m, rm, atol=1e-10)
    np.testing.assert_allclose(c, rc, atol=1e-10)
    assert int(it) <= 2


# ----------------------------------------------------------------------------- GMM


@pytest.fixture(scope="module")
def clusters():
    rng = np.random.default_rng(12)
    centres = np.array(
        [
            [0.3, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
            [-0.3, 0.2, 0.0, 0.0, 1.0, 0.0, 0.0],
            [0.0, -0.3, 0.2, 0.5, 0.5, 0.5, 0.5],
        ]
    )
    sizes = (30, 20, 10)
    rep = np.concatenate([np.repeat(c[None], n, 0) for c, n in zip(centres, sizes)])
    x = np.array(jax.vmap(lambda p, u: mf.exp(R3S3, p, u))(rep, 0.04 * rng.normal(size=(60, 6))))
    x[::3, 3:] *= -1
    gmm, curve, used = mf.fit_gmm(jax.random.PRNGKey(0), R3S3, x.astype(np.float32), 3, 30, n_restarts=2)
    return centres, np.array(sizes) / 60, x, gmm, curve, used


def test_gmm_recovers_known_orientation_clusters(clusters):
    centres, weights, x, gmm, curve, used = clusters
    assert gmm.means.dtype == np.float32
    order = [int(np.argmin([mf.distance(R3S3, m, c) for m in gmm.means])) for c in centres]
    assert sorted(order) == [0, 1, 2]
    for c, k, w in zip(centres, order, weights):
        assert float(mf.distance(R3S3, gmm.means[k], c)) < 0.03
        np.testing.assert_allclose(gmm.weights[k], w, atol=1e-5)
    curve = np.asarray(curve, np.float64)
    assert np.all(np.diff(curve) >= -1e-3 * np.abs(curve[1:]))
    assert 1 <= int(used) < 30  # stopped by the criterion, not the bound
    np.testing.assert_allclose(curve[-1], mf.gmm_log_likelihood(R3S3, gmm, x.astype(np.float32)), rtol=1e-5)


def test_gmr_on_the_fitted_model_gives_the_cluster_orientation(clusters):
    centres, _, _, gmm, _, _ = clusters
    for c in centres:
        q, cov, it = mf.gmr(R3S3, gmm.weights, gmm.means, gmm.covs, c[:3].astype(np.float32), (0,), (1,))
        assert float(mf.distance(S3, q, c[3:])) < 0.03
        assert np.all(np.linalg.eigvalsh(np.asarray(cov, np.float64)) > 0)
        assert 1 <= int(it) < 50


# ----------------------------------------------------------------------------- validation


def test_inputs_are_validated_or_normalised():
    q = np.array([1.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="unit quaternions"):
        mf.log(S3, q, np.array([2.0, 0.0, 0.0, 0.0]))
    with pytest.raises(ValueError, match="shape"):
        mf.log(R3S3, np.zeros(6), q)
    with pytest.raises(ValueError, match="shape"):
        mf.exp(S3, q, np.zeros(4))
    with pytest.raises(ValueError, match="Manifold"):
        mf.log("S3", q, q)
    with pytest.raises(ValueError, match="parts"):
        mf.Manifold((3, "SO3"))
    with pytest.raises(ValueError, match="positive-definite"):
        mf.logpdf(S3, q, q, -np.eye(3))
    with pytest.raises(ValueError, match="in_parts"):
        mf.condition(R3S3, np.r_[np.zeros(3), q], np.eye(6), np.zeros(3), (0,), (0,))
    with pytest.raises(ValueError, match="non-finite"):
        mf.exp(S3, q, np.array([np.nan, 0, 0]))
    # within QUAT_TOL of unit norm: normalised, same result as the unit quaternion
    b = _quats(np.random.default_rng(13), 1)[0]
    np.testing.assert_allclose(mf.log(S3, q * (1 + 5e-4), b * (1 - 5e-4)), mf.log(S3, q, b), atol=1e-12)


def test_jit_and_vmap_agree_with_single_calls():
    rng = np.random.default_rng(14)
    a = np.concatenate([rng.normal(size=(4, 3)), _quats(rng, 4)], axis=1)
    b = np.concatenate([rng.normal(size=(4, 3)), _quats(rng, 4)], axis=1)
    batched = jax.jit(jax.vmap(lambda x, y: mf.log(R3S3, x, y)))(a, b)
    single = np.stack([mf.log(R3S3, x, y) for x, y in zip(a, b)])
    np.testing.assert_allclose(batched, single, atol=1e-12)


class TestJitAndEager(chex.TestCase):
    """The maps of R^3 x S^3 and the quaternion product, traced under jit and run eagerly, against
    SciPy's rotations and the float64 Hamilton product (the shapes of the docstrings)."""

    @chex.variants(with_jit=True, without_jit=True)
    def test_log_exp_distance_and_quat_mul(self):
        rng = np.random.default_rng(31)
        a = np.concatenate([rng.normal(size=3), _quats(rng, 1)[0]])
        b = np.concatenate([rng.normal(size=3), _quats(rng, 1)[0]])
        u = self.variant(lambda p, q: mf.log(R3S3, p, q))(a, b)
        chex.assert_shape(u, (6,))
        np.testing.assert_allclose(u[:3], b[:3] - a[:3], atol=1e-12)
        np.testing.assert_allclose(u[3:], _np_log(a[3:], b[3:]), atol=1e-10)
        back = self.variant(lambda p, v: mf.exp(R3S3, p, v))(a, u)
        chex.assert_shape(back, (7,))
        np.testing.assert_allclose(back[:3], b[:3], atol=1e-12)
        np.testing.assert_allclose(abs(back[3:] @ b[3:]), 1.0, atol=1e-12)
        d = self.variant(lambda p, q: mf.distance(R3S3, p, q))(a, b)
        chex.assert_shape(d, ())
        np.testing.assert_allclose(
            d, np.linalg.norm(np.concatenate([b[:3] - a[:3], _np_log(a[3:], b[3:])])), atol=1e-10
        )
        q = self.variant(mf.quat_mul)(a[3:], b[3:])
        chex.assert_shape(q, (4,))
        np.testing.assert_allclose(q, _np_qmul(a[3:], b[3:]), atol=1e-14)
