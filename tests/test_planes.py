"""Plane extraction (volumetric AHC), plane features (Table II) and scene point clouds (paper 004)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial import ConvexHull
from scipy.spatial.transform import Rotation

from jaxtele.methods import planes

HALF = np.array([0.15, 0.10, 0.06])
ROT = Rotation.from_euler("xyz", [0.3, -0.2, 0.5]).as_matrix()
CENTER = np.array([0.1, -0.05, 0.3])
KW = dict(cell_size=0.025, max_cells=384, max_planes=8, min_cell_points=5, min_plane_points=40, mse_threshold=1e-5)


def _box_scene(present=True):
    boxes = planes.Boxes(
        center=jnp.asarray(CENTER[None]),
        rot=jnp.asarray(ROT[None]),
        half=jnp.asarray(HALF[None]),
        present=jnp.array([present]),
    )
    cyl = planes.Cylinders(
        center=jnp.zeros((0, 3)),
        rot=jnp.zeros((0, 3, 3)),
        radius=jnp.zeros((0,)),
        half_height=jnp.zeros((0,)),
        present=jnp.zeros((0,), bool),
    )
    return planes.Scene(boxes, cyl)


N_JUNK = 400
SHIFT = np.array([1.0, 0, 0])


@pytest.fixture(scope="module")
def box_cloud():
    """The box cloud with N_JUNK masked junk points appended; extracted twice in one vmapped call,
    the second time shifted by SHIFT with other junk (one compilation for the whole file)."""
    points, mask = planes.sample_scene(jax.random.PRNGKey(0), _box_scene(), 6000, None, noise=0.001)
    rng = np.random.default_rng(2)
    junk = rng.uniform(-1, 1, (2, N_JUNK, 3))
    p = np.concatenate([np.stack([points, np.asarray(points) + SHIFT]), junk], axis=1)
    m = np.concatenate([np.stack([mask, mask]), np.zeros((2, N_JUNK), bool)], axis=1)
    f = jax.vmap(lambda p, m, vp: planes.extract_planes(p, m, vp, **KW))
    both, labels = f(jnp.asarray(p), jnp.asarray(m), jnp.stack([CENTER, CENTER + SHIFT]))
    first = jax.tree.map(lambda a: a[0], both)
    return p[0], m[0], first, np.asarray(labels[0]), both


def test_box_faces_recovered(box_cloud):
    """All six faces of a rotated 30 x 20 x 12 cm box (1 mm noise, 2.5 cm cells): each true face
    matches one plane with normal within 2 degrees, offset within 2 mm, centroid within 2 cm of
    the face centre and hull area within 35 % of the face area (edge cells are non-planar and
    dropped, and the refinement regrows the support by whole refinement cells, so the support is
    smaller than the face and off its centre by up to a cell)."""
    _, _, found, _, _ = box_cloud
    valid = np.asarray(found.valid)
    assert valid.sum() == 6
    normal, centroid = np.asarray(found.normal)[valid], np.asarray(found.centroid)[valid]
    area = np.asarray(found.hull_area)[valid]
    used = set()
    for axis in range(3):
        for sign in (1, -1):
            out = sign * ROT[:, axis]
            face_c = CENTER + HALF[axis] * out
            face_area = 4 * np.prod(np.delete(HALF, axis))
            cos = normal @ (-out)  # viewpoint at the centre: normals point inwards
            k = int(np.argmax(cos))
            assert k not in used
            used.add(k)
            assert np.degrees(np.arccos(min(cos[k], 1.0))) < 2.0
            assert abs((centroid[k] - face_c) @ out) < 2e-3
            assert np.linalg.norm(centroid[k] - face_c) < 0.02
            assert abs(area[k] - face_area) / face_area < 0.35
            assert area[k] <= face_area * 1.03


def test_rmse_count_and_labels_consistent(box_cloud):
    points, mask, found, labels, _ = box_cloud
    for k in np.nonzero(np.asarray(found.valid))[0]:
        sup = points[labels == k]
        assert len(sup) == int(found.count[k])
        dist = (sup - np.asarray(found.centroid[k])) @ np.asarray(found.normal[k])
        np.testing.assert_allclose(np.sqrt(np.mean(dist**2)), found.rmse[k], rtol=1e-3, atol=1e-6)
        assert float(found.rmse[k]) <= np.sqrt(KW["mse_threshold"]) + 1e-9  # by construction
        np.testing.assert_allclose(sup.mean(0), found.centroid[k], atol=1e-6)
    assert np.all(labels[~mask] == -1)
    invalid = ~np.asarray(found.valid)
    assert np.all(np.asarray(found.count)[invalid] == 0)


def test_hull_area_against_scipy(box_cloud):
    """The support-function polygon contains the hull: area >= the hull's, at most 3 % more at 128
    directions (the worst case of a square is 2.5 %), and within 0.2 % at 2048 directions."""
    points, _, found, labels, _ = box_cloud
    for k in np.nonzero(np.asarray(found.valid))[0]:
        n = np.asarray(found.normal[k], np.float64)
        u = np.cross(n, [1.0, 0, 0] if abs(n[0]) < 0.9 else [0, 1.0, 0])
        u /= np.linalg.norm(u)
        v = np.cross(n, u)
        q = (points[labels == k] - np.asarray(found.centroid[k])) @ np.stack([u, v], 1)
        hull = ConvexHull(q).volume
        assert hull * (1 - 1e-9) <= float(found.hull_area[k]) <= hull * 1.03
        assert abs(float(planes.hull_area(q, 2048)) - hull) <= 2e-3 * hull
        np.testing.assert_allclose(found.radius[k], np.max(np.linalg.norm(q, axis=1)), rtol=1e-4)


def test_smallest_eigenvalue():
    a = np.random.default_rng(1).normal(size=(50, 3, 3))
    a = a @ np.swapaxes(a, 1, 2)
    a[0] = np.diag([2.0, 2.0, 2.0])  # p = 0 branch
    got = planes.smallest_eigenvalue_3x3(jnp.asarray(a))
    np.testing.assert_allclose(got, np.linalg.eigvalsh(a)[:, 0], rtol=1e-7, atol=1e-9)


def test_unvmapped_call_and_shift(box_cloud):
    """The plain call on the cloud without the junk equals the vmapped one (masked points are
    ignored, vmap changes nothing); the shifted copy gives shifted planes."""
    points, mask, found, _, both = box_cloud
    single, _ = planes.extract_planes(points[:-N_JUNK], mask[:-N_JUNK], CENTER, **KW)
    np.testing.assert_allclose(single.normal, found.normal, atol=1e-9)
    np.testing.assert_allclose(single.count, found.count)
    np.testing.assert_allclose(single.hull_area, found.hull_area, rtol=1e-9)
    np.testing.assert_allclose(both.count[1], found.count)
    np.testing.assert_allclose(both.normal[1], found.normal, atol=1e-6)
    np.testing.assert_allclose(
        both.centroid[1], np.asarray(found.centroid) + SHIFT * np.asarray(found.valid)[:, None], atol=1e-6
    )


def test_plane_features_against_numpy(box_cloud):
    _, _, found, _, _ = box_cloud
    rng = np.random.default_rng(3)
    T = []
    for _ in range(3):
        t = np.eye(4)
        t[:3, :3] = Rotation.random(random_state=rng).as_matrix()
        t[:3, 3] = rng.normal(size=3)
        T.append(t)
    T_wb, T_we, T_wt = T
    f = np.asarray(planes.plane_features(found, T_wb, T_we, T_wt, "sap"))
    g = np.asarray(planes.plane_features(found, T_wb, T_we, T_wt, "rnn"))
    assert f.shape == (8, 15) and g.shape == (8, 9)
    for k in range(8):
        if not found.valid[k]:
            assert np.all(f[k] == 0) and np.all(g[k] == 0)
            continue
        n, c = np.asarray(found.normal[k]), np.asarray(found.centroid[k])
        p_wt = T_wt[:3, 3]
        inv = lambda A, y: np.linalg.solve(A, np.append(y, 1.0))[:3]
        want = [
            found.count[k] / 1e6,
            found.rmse[k],
            found.hull_area[k] / (np.pi * found.radius[k] ** 2),
            abs(n @ (p_wt - c)),
            T_wt[:3, 0] @ n,
            np.linalg.norm(c - p_wt),
            *(T_we[:3, :3].T @ n),
            *inv(T_we, c),
            *inv(T_wb, c),
        ]
        np.testing.assert_allclose(f[k], want, rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(g[k], [*inv(T_we, c), *(T_wb[:3, :3].T @ n), *inv(T_wb, c)], rtol=1e-6, atol=1e-9)
    assert planes.plane_feature_names("sap").__len__() == 15


def test_sample_scene_culling_and_occlusion():
    """Back faces culled from a camera above; a box standing on a table hides the table under it."""
    table = (np.array([0, 0, -0.01]), np.array([0.3, 0.3, 0.01]))
    block = (np.array([0, 0, 0.05]), np.array([0.05, 0.05, 0.05]))
    boxes = planes.Boxes(
        center=jnp.asarray(np.stack([table[0], block[0]])),
        rot=jnp.asarray(np.stack([np.eye(3)] * 2)),
        half=jnp.asarray(np.stack([table[1], block[1]])),
        present=jnp.array([True, True]),
    )
    cyl = planes.Cylinders(
        jnp.zeros((0, 3)), jnp.zeros((0, 3, 3)), jnp.zeros((0,)), jnp.zeros((0,)), jnp.zeros((0,), bool)
    )
    cam = np.eye(4)
    cam[:3, :3] = np.diag([1.0, -1.0, -1.0])  # looking down
    cam[:3, 3] = [0, 0, 1.0]
    x, m = planes.sample_scene(jax.random.PRNGKey(1), planes.Scene(boxes, cyl), 3000, cam)
    x, m = np.asarray(x), np.asarray(m)
    seen = x[m]
    assert np.all(seen[:, 2] > -1e-9)  # no bottom faces
    on_table = np.abs(seen[:, 2]) < 1e-9
    under = on_table & np.all(np.abs(seen[:, :2]) < 0.05 - 1e-3, axis=1)
    assert on_table.sum() > 100 and under.sum() == 0
    x2, m2 = planes.sample_scene(jax.random.PRNGKey(1), planes.Scene(boxes, cyl), 3000, cam, fov=0.2)
    assert np.all(np.linalg.norm(np.asarray(x2)[np.asarray(m2), :2], axis=1) < 0.11)


def test_bad_input():
    with pytest.raises(ValueError, match="points"):
        planes.extract_planes(np.zeros((10, 2)))
    with pytest.raises(ValueError, match="no valid points"):
        planes.extract_planes(np.zeros((10, 3)), np.zeros(10, bool))
    with pytest.raises(ValueError, match="non-finite"):
        planes.extract_planes(np.full((10, 3), np.nan))
    with pytest.raises(ValueError, match="cell_size"):
        planes.extract_planes(np.zeros((10, 3)), cell_size=0.0)
    with pytest.raises(ValueError, match="kind"):
        planes.plane_feature_names("other")
    found = planes.Planes(*(jnp.zeros((4, 3)),) * 2, *(jnp.zeros(4),) * 4, jnp.zeros(4, bool))
    with pytest.raises(ValueError, match="T_we"):
        planes.plane_features(found, np.eye(4), np.eye(3), np.eye(4))


# Planes of known pose near object edges: a table top, a yawed 9 x 7 x 6 cm box on it and a
# capped cylinder (a jar), seen obliquely from 45 cm by the EAR wrist camera's settings.
_EDGE_NOISE = 0.002
_EDGE_KW = {"cell_size": 0.03, "min_cell_points": 4, "min_plane_points": 20, "mse_threshold": 2.5e-5, "max_planes": 16}


def _edge_scene():
    yaw = Rotation.from_euler("z", 0.4).as_matrix()
    boxes = planes.Boxes(
        center=jnp.array([[0.5, 0.0, -0.02], [0.45, 0.05, 0.03]]),
        rot=jnp.stack([jnp.eye(3), jnp.asarray(yaw)]),
        half=jnp.array([[0.4, 0.5, 0.02], [0.045, 0.035, 0.03]]),
        present=jnp.ones(2, bool),
    )
    cyl = planes.Cylinders(
        center=jnp.array([[0.55, 0.12, 0.05]]),
        rot=jnp.eye(3)[None],
        radius=jnp.array([0.05]),
        half_height=jnp.array([0.05]),
        present=jnp.ones(1, bool),
    )
    cam = np.eye(4)
    cam[:3, :3] = Rotation.from_euler("x", np.pi + 0.3).as_matrix()
    cam[:3, 3] = [0.5, 0.15, 0.45]
    faces = [
        ("table", np.array([0, 0, 1.0]), np.zeros(3), lambda x: np.ones(len(x), bool)),
        (
            "box top",
            np.array([0, 0, 1.0]),
            np.array([0.45, 0.05, 0.06]),
            lambda x: np.all(np.abs((x - [0.45, 0.05, 0.06]) @ yaw[:, :2]) <= [0.045, 0.035], axis=1),
        ),
        (
            "jar top",
            np.array([0, 0, 1.0]),
            np.array([0.55, 0.12, 0.10]),
            lambda x: np.hypot(x[:, 0] - 0.55, x[:, 1] - 0.12) <= 0.05,
        ),
    ]
    return planes.Scene(boxes, cyl), cam, faces


@pytest.fixture(scope="module")
def edge_planes():
    scene, cam, faces = _edge_scene()
    pts, mask = planes.sample_scene(
        jax.random.PRNGKey(1), scene, 8192, cam, fov=np.radians(100), max_range=1.2, noise=_EDGE_NOISE
    )
    pts, mask = np.asarray(pts), np.asarray(mask)
    out = {r: planes.extract_planes(pts, mask, cam[:3, 3], refine=r, **_EDGE_KW) for r in (0, 2)}
    return np.asarray(pts, np.float64), mask, faces, out


def _face_fit(pts, mask, normal, point, inside):
    """The true face's samples (within 3 noise sigma of its plane, inside its outline) and their
    float64 least-squares plane (centroid, unit normal)."""
    on = mask & (np.abs((pts - point) @ normal) < 3 * _EDGE_NOISE) & inside(pts)
    q = pts[on]
    c = q.mean(0)
    return on, c, np.linalg.svd(q - c)[2][-1]


def test_refinement_recovers_planes_near_edges(edge_planes):
    """With the refinement (Feng et al. 2014, Algorithm 4), the plane holding most of each true
    face's samples has its normal within 0.5 degrees and its offset within 0.5 mm of the float64
    least-squares plane of those samples, at least 90 % of its support on the face and at least
    85 % of the face's samples in its support (the rest lie at the rim, within a refinement cell of
    the side faces' samples); without
    it, the table's cells at the box's and jar's foot absorb more than twice as many of their
    side faces' samples (with it, those left lie within 3 sigma of the table: at the foot)."""
    pts, mask, faces, out = edge_planes
    found, labels = out[2]
    labels = np.asarray(labels)
    for name, n_true, p_true, inside in faces:
        on, c_ref, n_ref = _face_fit(pts, mask, n_true, p_true, inside)
        assert on.sum() >= 40, name
        ks, cnt = np.unique(labels[on & (labels >= 0)], return_counts=True)
        k = ks[np.argmax(cnt)]
        n_k = np.asarray(found.normal[k], np.float64)
        c_k = np.asarray(found.centroid[k], np.float64)
        assert np.degrees(np.arccos(min(1.0, abs(n_k @ n_ref)))) < 0.5, name
        assert abs((c_ref - c_k) @ n_k) < 5e-4, name
        support = labels == k
        assert (support & on).sum() >= 0.9 * support.sum(), name
        assert (support & on).sum() >= 0.85 * on.sum(), name
    # The side faces of the box and the jar: samples off every horizontal face, above the table.
    side = mask & (pts[:, 2] > 3 * _EDGE_NOISE)
    for _name, n_true, p_true, inside in faces[1:]:
        side &= ~_face_fit(pts, mask, n_true, p_true, inside)[0]
    table = {r: np.asarray(out[r][1]) == np.argmax(np.asarray(out[r][0].count)) for r in out}
    assert (table[0] & side).sum() > 2 * (table[2] & side).sum() + 10


def test_refinement_support_and_fit_consistent(edge_planes):
    """The refined planes' count, centroid and rmse are those of their supporting points."""
    pts, _, _, out = edge_planes
    found, labels = out[2]
    labels = np.asarray(labels)
    for k in np.nonzero(np.asarray(found.valid))[0]:
        sup = pts[labels == k]
        assert len(sup) == int(found.count[k])
        np.testing.assert_allclose(sup.mean(0), found.centroid[k], atol=2e-6)
        dist = (sup - np.asarray(found.centroid[k], np.float64)) @ np.asarray(found.normal[k], np.float64)
        np.testing.assert_allclose(np.sqrt(np.mean(dist**2)), found.rmse[k], rtol=2e-3, atol=1e-6)


def test_refinement_grows_only_near_the_plane():
    """Region growing reaches ``grow_rings`` refinement cells beyond a plane's eroded core: on a
    20 cm square patch (0.5 mm noise), lone samples in its plane 1 cm beyond its edge join it,
    and lone samples in its plane 20 cm away (too few per cell to be planar) do not, with the
    refinement or without it. On the same patch without noise the band is the floor alone
    (1e-4 refinement cells squared, 0.15 mm): samples in the plane join, samples 0.5 mm off it
    do not."""
    rng = np.random.default_rng(3)
    g = np.arange(0.0, 0.2 + 1e-9, 0.004)
    patch = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    noise = rng.normal(0, 5e-4, (len(patch), 1))
    # beyond the patch's edge at y = 0.2 in extraction cells of their own (one sample each)
    near = np.array([[0.05, 0.211, 0.0], [0.15, 0.211, 0.0], [0.1, 0.212, 0.0], [0.02, 0.212, 0.0]])
    far = np.array([[0.4, 0.05, 0.0], [0.4, 0.12, 0.0], [0.1, 0.4, 0.0], [-0.2, 0.1, 0.0]])
    kw = {"cell_size": 0.03, "min_cell_points": 4, "min_plane_points": 20, "mse_threshold": 2.5e-5, "max_planes": 4}
    n = len(patch)

    def labels(z, near, refine):
        pts = np.concatenate([np.concatenate([patch, z], axis=1), near, far])
        lab = np.asarray(planes.extract_planes(pts, None, np.array([0.1, 0.1, 0.5]), refine=refine, **kw)[1])
        k = np.bincount(lab[:n][lab[:n] >= 0]).argmax()
        assert np.mean(lab[:n] == k) > 0.95, refine
        assert np.all(lab[n + len(near) :] == -1), (refine, lab[n + len(near) :])
        return lab[n : n + len(near)], k

    assert np.all(np.equal(*labels(noise, near, 2))), "near samples join"
    labels(noise, near, 0)
    off = near + np.array([0.0, 0.0, 5e-4]) * (np.arange(4) >= 2)[:, None]
    got, k = labels(np.zeros((n, 1)), off, 2)
    np.testing.assert_array_equal(got, [k, k, -1, -1])
