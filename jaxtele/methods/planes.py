"""Planes from point clouds for the snap action of paper 004 (section III-B, Table II).

Extraction follows the agglomerative hierarchical clustering (AHC) of Feng, Taguchi and Kamat
("Fast plane extraction in organized point clouds using agglomerative hierarchical clustering",
ICRA 2014), gridded volumetrically instead of in image space as paper 004 does:

1. Points are binned into cubic cells of edge ``cell_size``; each cell's mean and scatter matrix
   are accumulated (two passes, so the scatter is numerically stable in float32). A cell is planar
   when it holds at least ``min_cell_points`` points and its plane-fit MSE (the smallest eigenvalue
   of its covariance) is at most ``mse_threshold``.
2. The ``max_cells`` planar cells with the most points become the graph's nodes; two nodes are
   adjacent when their cells touch (26-neighbourhood).
3. AHC: repeatedly take the active node of smallest MSE and merge it with the adjacent active node
   (or finalised cluster) whose union has the smallest MSE, if that MSE is at most
   ``mse_threshold``; otherwise the node is finalised (leaves the queue, stays in the graph, so a
   fragment closed early can still be absorbed by a later cluster of the same plane; Feng et al.
   remove it; their refinement repairs such splits). Unions are exact (Chan et al.'s
   pairwise update of mean and scatter). The loop is one ``lax.while_loop``, at most
   2 * max_cells steps.
4. Finalised clusters with at least ``min_plane_points`` points are planes; the ``max_planes``
   largest are kept.
5. Refinement (Feng et al.'s Algorithm 4, ``refine`` > 0; ``_refine``): on a grid of cells of
   edge ``cell_size / refine`` (nested in the extraction's cells), every plane's border cells (an
   occupied neighbour outside the plane) are eroded, the plane is refitted on the rest, and the
   points within ``grow_rings`` cells of it join it point by point when within 3 sigma of it (the
   nearest plane wins). Cells straddling an object's edge hold points of both faces; without
   this step the planes next to an edge are tilted towards the other face and a table absorbs
   the foot of every object's side faces (tests/test_planes.py, planes of known pose).
6. Every plane is refitted on its supporting points; those with fewer than ``min_plane_points``
   are dropped. Normals point towards ``viewpoint``.

The convex-hull area of the supporting points projected to the plane comes from the support
function in ``n_directions`` evenly spaced directions: the polygon bounded by those support lines
contains the hull, and exceeds its area by at most sum_e L_e^2 * pi / (4 n_directions) over the
hull's edges e (about 2.5 % of a square at 128 directions, less for round shapes).

Poses are 4x4 homogeneous matrices T = [[R, p], [0, 1]] in the world frame. Paper 004 calls the
tool axis R_wt.x (the tool-tip frame's x axis); we keep that convention.

Point clouds for simulated scenes come from ``sample_scene``: area-weighted samples on the
surfaces of boxes and capped cylinders, Gaussian noise, back faces culled and points inside
another solid dropped (contact occlusion), optionally limited to a camera's view cone and range
(no inter-object occlusion beyond that). It runs on CPU; rendered depth is not needed.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.typing import ArrayLike

from jaxtele.core import _validate

__all__ = [
    "Planes",
    "Boxes",
    "Cylinders",
    "Scene",
    "extract_planes",
    "plane_features",
    "plane_feature_names",
    "sample_scene",
    "hull_area",
    "pose",
    "smallest_eigenvalue_3x3",
    "N_PLANE_FEATURES",
]

# Grid keys: cell coordinates are clipped to [0, _GRID) per axis and packed in one int32.
_GRID = 1024
_EMPTY_KEY = np.iinfo(np.int32).max

N_PLANE_FEATURES = {"sap": 15, "rnn": 9}


class Planes(NamedTuple):
    """Up to P planes; slots with ``valid`` False hold zeros.

    normal (P, 3) unit, towards the viewpoint; centroid (P, 3); count (P,) supporting points;
    rmse (P,) root mean squared distance of the supporting points to the plane; hull_area (P,)
    area of their convex hull in the plane; radius (P,) r_m = max distance of a projected point to
    the centroid; valid (P,) bool.
    """

    normal: jnp.ndarray
    centroid: jnp.ndarray
    count: jnp.ndarray
    rmse: jnp.ndarray
    hull_area: jnp.ndarray
    radius: jnp.ndarray
    valid: jnp.ndarray


class Boxes(NamedTuple):
    """B boxes: center (B, 3), rot (B, 3, 3) columns are the box axes, half (B, 3) half extents,
    present (B,) bool (absent boxes produce no points and occlude nothing)."""

    center: jnp.ndarray
    rot: jnp.ndarray
    half: jnp.ndarray
    present: jnp.ndarray


class Cylinders(NamedTuple):
    """C capped cylinders: center (C, 3), rot (C, 3, 3) with the axis as third column,
    radius (C,), half_height (C,), present (C,) bool."""

    center: jnp.ndarray
    rot: jnp.ndarray
    radius: jnp.ndarray
    half_height: jnp.ndarray
    present: jnp.ndarray


class Scene(NamedTuple):
    boxes: Boxes
    cylinders: Cylinders


def pose(rot: ArrayLike, pos: ArrayLike) -> jax.Array:
    """R (3, 3), p (3,) -> T (4, 4)."""
    T = jnp.eye(4, dtype=jnp.result_type(rot, pos))
    return T.at[:3, :3].set(rot).at[:3, 3].set(pos)


def _inv_apply(T, x):
    """T^-1 x for points x (..., 3)."""
    return (x - T[:3, 3]) @ T[:3, :3]


# ---------------------------------------------------------------------------------------------
# Extraction


class _Stats(NamedTuple):
    n: jnp.ndarray  # (M,)
    mean: jnp.ndarray  # (M, 3)
    scatter: jnp.ndarray  # (M, 3, 3) sum of (p - mean)(p - mean)^T


def _merge(a: _Stats, b: _Stats) -> _Stats:
    n = a.n + b.n
    safe = jnp.maximum(n, 1.0)
    delta = b.mean - a.mean
    mean = a.mean + delta * (b.n / safe)[..., None]
    w = (a.n * b.n / safe)[..., None, None]
    scatter = a.scatter + b.scatter + w * delta[..., :, None] * delta[..., None, :]
    return _Stats(n, mean, scatter)


def smallest_eigenvalue_3x3(a: jax.Array) -> jax.Array:
    """Smallest eigenvalue of symmetric a (..., 3, 3), closed form (Smith 1961): elementwise
    arithmetic, much cheaper than a batched LAPACK call inside the merge loop."""
    q = (a[..., 0, 0] + a[..., 1, 1] + a[..., 2, 2]) / 3
    p1 = a[..., 0, 1] ** 2 + a[..., 0, 2] ** 2 + a[..., 1, 2] ** 2
    p2 = (a[..., 0, 0] - q) ** 2 + (a[..., 1, 1] - q) ** 2 + (a[..., 2, 2] - q) ** 2 + 2 * p1
    p = jnp.sqrt(p2 / 6)
    safe_p = jnp.where(p > 0, p, 1.0)
    b = (a - q[..., None, None] * jnp.eye(3, dtype=a.dtype)) / safe_p[..., None, None]
    det = (
        b[..., 0, 0] * (b[..., 1, 1] * b[..., 2, 2] - b[..., 1, 2] * b[..., 2, 1])
        - b[..., 0, 1] * (b[..., 1, 0] * b[..., 2, 2] - b[..., 1, 2] * b[..., 2, 0])
        + b[..., 0, 2] * (b[..., 1, 0] * b[..., 2, 1] - b[..., 1, 1] * b[..., 2, 0])
    )
    r = jnp.clip(det / 2, -1.0, 1.0)
    phi = jnp.arccos(r) / 3
    return jnp.where(p > 0, q + 2 * p * jnp.cos(phi + 2 * jnp.pi / 3), q)


def _mse(s: _Stats):
    cov = s.scatter / jnp.maximum(s.n, 1.0)[..., None, None]
    return jnp.maximum(smallest_eigenvalue_3x3(cov), 0.0)


def _support_hull(q, labels, n_planes, n_directions):
    """Support-function polygon of 2D points q (N, 2) per label in [0, n_planes) (others ignored).

    Returns (area (P,), radius (P,)).
    """
    theta = jnp.arange(n_directions) * (2 * jnp.pi / n_directions)
    d = jnp.stack([jnp.cos(theta), jnp.sin(theta)], axis=1).astype(q.dtype)  # (K, 2)
    seg = jnp.where(labels >= 0, labels, n_planes)
    h = jax.ops.segment_max(q @ d.T, seg, num_segments=n_planes + 1)[:n_planes]  # (P, K)
    r = jax.ops.segment_max(jnp.linalg.norm(q, axis=1), seg, num_segments=n_planes + 1)[:n_planes]
    h = jnp.where(jnp.isfinite(h), h, 0.0)
    r = jnp.where(jnp.isfinite(r), r, 0.0)
    h1 = jnp.roll(h, -1, axis=1)
    c0, s0 = d[:, 0], d[:, 1]
    c1, s1 = jnp.roll(c0, -1), jnp.roll(s0, -1)
    det = jnp.sin(2 * jnp.pi / n_directions)
    vx = (h * s1 - h1 * s0) / det
    vy = (h1 * c0 - h * c1) / det
    area = 0.5 * jnp.sum(vx * jnp.roll(vy, -1, axis=1) - jnp.roll(vx, -1, axis=1) * vy, axis=1)
    return jnp.maximum(area, 0.0), r


def hull_area(points2d: ArrayLike, n_directions: int = 128) -> jax.Array:
    """Convex-hull area of 2D points (N, 2) from the support function (module docstring).
    Concrete points must be finite (ValueError naming ``points2d``)."""
    n_directions = _validate.positive_int("n_directions", n_directions, 3)
    if _validate.is_concrete(points2d):
        _validate.array("points2d", points2d, (None, 2))
    elif len(_validate.shape_of(points2d)) != 2 or _validate.shape_of(points2d)[-1] != 2:
        raise ValueError(f"points2d: expected shape (N, 2), got {_validate.shape_of(points2d)}")
    q = jnp.asarray(points2d)
    q = q - q.mean(axis=0)
    area, _ = _support_hull(q, jnp.zeros(q.shape[0], jnp.int32), 1, n_directions)
    return area[0]


def _plane_basis(n):
    """Two unit vectors (3,), (3,) orthogonal to unit n and to each other."""
    a = jnp.where(jnp.abs(n[0]) < 0.9, jnp.array([1.0, 0, 0], n.dtype), jnp.array([0, 1.0, 0], n.dtype))
    u = jnp.cross(n, a)
    u = u / jnp.linalg.norm(u)
    return u, jnp.cross(n, u)


def _fit(points, w, slot, n_slots):
    """Weighted plane fits of the points (N, 3) labelled slot (N,) in [0, n_slots) (others ignored)
    -> (count (P,), centroid (P, 3), normal (P, 3) unit, mse (P,) smallest covariance eigenvalue).
    Two passes (mean, then scatter about it), so the fit is stable in float32."""
    seg = jnp.where(slot >= 0, slot, n_slots)
    n = jax.ops.segment_sum(w, seg, num_segments=n_slots + 1)[:n_slots]
    mean = jax.ops.segment_sum(points * w[:, None], seg, num_segments=n_slots + 1)[:n_slots]
    mean = mean / jnp.maximum(n, 1.0)[:, None]
    dev = (points - mean[jnp.minimum(seg, n_slots - 1)]) * w[:, None]
    scatter = jax.ops.segment_sum(dev[:, :, None] * dev[:, None, :], seg, num_segments=n_slots + 1)[:n_slots]
    evals, evecs = jnp.linalg.eigh(scatter / jnp.maximum(n, 1.0)[:, None, None])
    return n, mean, evecs[:, :, 0], jnp.maximum(evals[:, 0], 0.0)


def _cells(local, mask, size):
    """Cubic cells of edge ``size`` of the points local (N, 3) (coordinates >= 0) -> (inv (N,) each
    point's cell, uniq (N,) the sorted distinct cell keys, _EMPTY_KEY after the last; masked
    points share the cell _EMPTY_KEY). One sort: cheaper to compile and run than jnp.unique."""
    N = local.shape[0]
    ijk = jnp.clip(jnp.floor(local / size), 0, _GRID - 1).astype(jnp.int32)
    key = jnp.where(mask, (ijk[:, 0] * _GRID + ijk[:, 1]) * _GRID + ijk[:, 2], _EMPTY_KEY)
    order = jnp.argsort(key)
    sk = key[order]
    first = jnp.concatenate([jnp.ones((1,), bool), sk[1:] != sk[:-1]])
    seg = jnp.cumsum(first) - 1
    inv = jnp.zeros((N,), jnp.int32).at[order].set(seg.astype(jnp.int32))
    return inv, jnp.full((N,), _EMPTY_KEY, jnp.int32).at[seg].set(sk)


# The 26 neighbours of a grid cell.
_NEIGHBOURS = np.array(
    [(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1) if (i, j, k) != (0, 0, 0)], np.int32
)
# Squared-distance floor of the region growing, in units of cell_size^2 (OUR VALUE): keeps the
# 3-sigma band of a noise-free plane (mse 0) from closing.
_GROW_FLOOR = 1e-4


def _cell_neighbours(uniq):
    """Sorted distinct cell keys uniq (C,) (empty slots _EMPTY_KEY) -> (C, 26) index of each
    occupied 26-neighbour in uniq, or -1."""
    ijk = jnp.stack([uniq // (_GRID * _GRID), (uniq // _GRID) % _GRID, uniq % _GRID], 1)
    nb = ijk[:, None, :] + jnp.asarray(_NEIGHBOURS)[None]
    inside = jnp.all((nb >= 0) & (nb < _GRID), axis=-1) & (uniq != _EMPTY_KEY)[:, None]
    nkey = (nb[..., 0] * _GRID + nb[..., 1]) * _GRID + nb[..., 2]
    pos = jnp.clip(jnp.searchsorted(uniq, nkey), 0, uniq.shape[0] - 1)
    return jnp.where(inside & (uniq[pos] == nkey), pos, -1).astype(jnp.int32)


def _refine(local, mask, coarse_pt, n_slots, min_plane_points, grow_rings, size):
    """Feng et al.'s refinement (ICRA 2014, Algorithm 4) on the volumetric grid -> each point's
    plane slot (N,) or -1.

    1. Erosion: a plane's cell with an occupied 26-neighbour cell outside the plane (another plane
       or a non-planar cell) is a border cell and leaves the plane (Feng's ERODE_ALL_BORDER); a
       cell at an object edge holds points of both faces, which tilt the coarse fit. A plane left
       with fewer than ``min_plane_points`` core points keeps its coarse cells as its core: at a
       few cells across (a jar lid at 3 cm cells) erosion would delete it, where Feng's 10-pixel
       blocks are small beside the planes of a depth image.
    2. The plane equation is refitted on the core (the update Feng's code leaves as a TODO).
    3. Point-wise region growing: a point of a cell that is no plane's core cell, within
       ``grow_rings`` cells of a plane's core, joins the plane when its squared distance to it is
       below 9 mse of the core fit (3 sigma, Feng's code), plus the floor _GROW_FLOOR cell_size^2;
       a point several planes claim goes to the nearest (Feng's distance map).
    Feng's last step, one more AHC pass over the refined planes, is not done: our AHC keeps
    finalised clusters as merge partners, which joins the fragments that pass repairs."""
    w = mask.astype(local.dtype)
    inv, uniq = _cells(local, mask, size)
    # Refinement cells nest in the extraction's cells: all points of one share its coarse plane.
    cell_slot = jax.ops.segment_max(coarse_pt, inv, num_segments=local.shape[0])
    nbr = _cell_neighbours(uniq)
    found = nbr >= 0
    nb_slot = jnp.where(found, cell_slot[jnp.maximum(nbr, 0)], -1)
    border = (cell_slot >= 0) & jnp.any(found & (nb_slot != cell_slot[:, None]), axis=1)
    core_cell = jnp.where(border, -1, cell_slot)
    core_pt = jnp.where(mask, core_cell[inv], -1)
    seg = jnp.where(core_pt >= 0, core_pt, n_slots)
    n_core = jax.ops.segment_sum(w, seg, num_segments=n_slots + 1)[:n_slots]
    keep_coarse = n_core < min_plane_points
    slot_c = jnp.maximum(cell_slot, 0)
    core_cell = jnp.where((cell_slot >= 0) & keep_coarse[slot_c], cell_slot, core_cell)
    core_pt = jnp.where(mask, core_cell[inv], -1)
    n_fit, centroid, normal, mse = _fit(local, w, core_pt, n_slots)
    planes_ok = n_fit > 0

    # Cells within grow_rings of each plane's core: (C, P), by repeated 26-neighbour dilation.
    reach = (core_cell[:, None] == jnp.arange(n_slots)[None]) & (core_cell >= 0)[:, None]
    for _ in range(grow_rings):
        reach = reach | jnp.any(found[:, :, None] & reach[jnp.maximum(nbr, 0)], axis=1)
    d2 = jnp.sum((local[:, None, :] - centroid[None]) * normal[None], axis=-1) ** 2  # (N, P)
    band = 9.0 * mse + _GROW_FLOOR * size**2
    claim = reach[inv] & (d2 <= band[None]) & planes_ok[None]
    nearest = jnp.argmin(jnp.where(claim, d2, jnp.inf), axis=1).astype(jnp.int32)
    grown = jnp.where(jnp.any(claim, axis=1) & mask, nearest, -1)
    return jnp.where(core_pt >= 0, core_pt, grown)


@functools.partial(
    jax.jit,
    static_argnames=(
        "cell_size",
        "max_cells",
        "max_planes",
        "min_cell_points",
        "mse_threshold",
        "min_plane_points",
        "n_directions",
        "refine",
        "grow_rings",
    ),
)
def _extract(
    points,
    mask,
    viewpoint,
    *,
    cell_size,
    max_cells,
    max_planes,
    min_cell_points,
    mse_threshold,
    min_plane_points,
    n_directions,
    refine,
    grow_rings,
):
    dtype = points.dtype
    N = points.shape[0]
    M, P = max_cells, max_planes
    w = mask.astype(dtype)
    # A common origin near the cloud keeps float32 sums small.
    origin = jnp.min(jnp.where(mask[:, None], points, jnp.inf), axis=0)
    origin = jnp.where(jnp.isfinite(origin), origin, 0.0)
    local = points - origin
    inv, uniq = _cells(local, mask, cell_size)
    n_cell = jax.ops.segment_sum(w, inv, num_segments=N)
    mean_cell = jax.ops.segment_sum(local * w[:, None], inv, num_segments=N) / jnp.maximum(n_cell, 1.0)[:, None]
    dev = (local - mean_cell[inv]) * w[:, None]
    scatter_cell = jax.ops.segment_sum(dev[:, :, None] * dev[:, None, :], inv, num_segments=N)
    cells = _Stats(n_cell, mean_cell, scatter_cell)
    planar = (n_cell >= min_cell_points) & (_mse(cells) <= mse_threshold) & (uniq != _EMPTY_KEY)

    # The graph: the M largest planar cells.
    score, idx = lax.top_k(jnp.where(planar, n_cell, -1.0), M)
    node_ok = score > 0
    node_ijk = jnp.stack([uniq[idx] // (_GRID * _GRID), (uniq[idx] // _GRID) % _GRID, uniq[idx] % _GRID], 1)
    node_ok_2 = node_ok[:, None] & node_ok[None, :]
    touch = jnp.all(jnp.abs(node_ijk[:, None, :] - node_ijk[None, :, :]) <= 1, axis=-1)
    adj = touch & node_ok_2 & ~jnp.eye(M, dtype=bool)
    zero = jnp.zeros((), dtype)
    stats = _Stats(
        jnp.where(node_ok, cells.n[idx], zero),
        cells.mean[idx],
        jnp.where(node_ok[:, None, None], cells.scatter[idx], zero),
    )

    def cond(carry):
        return jnp.any(carry[1])

    def body(carry):
        stats, active, alive, adj, label, mse = carry
        c = jnp.argmin(jnp.where(active, mse, jnp.inf))
        sc = jax.tree.map(lambda a: a[c], stats)
        merged = _merge(jax.tree.map(lambda a: jnp.broadcast_to(a, (M,) + a.shape), sc), stats)
        m_mse = _mse(merged)
        # Finalised clusters stay in the graph as merge partners, so that a fragment closed early
        # is still absorbed by a later cluster of the same plane.
        cand = adj[c] & alive
        j = jnp.argmin(jnp.where(cand, m_mse, jnp.inf))
        ok = cand[j] & (m_mse[j] <= mse_threshold)
        new_c = jax.tree.map(lambda a: a[j], merged)
        stats = jax.tree.map(lambda s, v: jnp.where(ok, s.at[c].set(v), s), stats, new_c)
        mse = jnp.where(ok, mse.at[c].set(m_mse[j]), mse)
        row = (adj[c] | adj[j]) & ~jnp.zeros(M, bool).at[c].set(True).at[j].set(True)
        adj = jnp.where(ok, adj.at[c].set(row).at[:, c].set(row).at[j].set(False).at[:, j].set(False), adj)
        active = jnp.where(ok, active.at[j].set(False), active.at[c].set(False))
        alive = jnp.where(ok, alive.at[j].set(False), alive)
        label = jnp.where(ok & (label == j), c.astype(label.dtype), label)
        return stats, active, alive, adj, label, mse

    carry = (stats, node_ok, node_ok, adj, jnp.arange(M, dtype=jnp.int32), _mse(stats))
    stats, _, alive, _, label, mse = lax.while_loop(cond, body, carry)

    is_plane = alive & (stats.n >= min_plane_points)
    pscore, roots = lax.top_k(jnp.where(is_plane, stats.n, -1.0), P)
    valid = pscore > 0

    # Per cell: node -> root -> plane slot (or -1); per point through its cell.
    slot_of_root = jnp.full((M,), -1, jnp.int32).at[roots].set(jnp.where(valid, jnp.arange(P, dtype=jnp.int32), -1))
    cell_slot = jnp.full((N,), -1, jnp.int32).at[idx].set(jnp.where(node_ok, slot_of_root[label], -1))
    point_plane = jnp.where(mask, cell_slot[inv], -1)
    if refine:
        point_plane = _refine(local, mask, point_plane, P, min_plane_points, grow_rings, cell_size / refine)
    count, mean, normal, mse = _fit(local, w, point_plane, P)
    valid = valid & (count >= min_plane_points)
    point_plane = jnp.where(valid[jnp.maximum(point_plane, 0)], point_plane, -1)
    centroid = mean + origin
    flip = jnp.sum(normal * (viewpoint - centroid), axis=1) < 0
    normal = jnp.where(flip[:, None], -normal, normal)

    u, v = jax.vmap(_plane_basis)(normal)
    lab = jnp.maximum(point_plane, 0)
    rel = points - centroid[lab]
    q = jnp.stack([jnp.sum(rel * u[lab], 1), jnp.sum(rel * v[lab], 1)], axis=1)
    area, radius = _support_hull(q, point_plane, P, n_directions)

    vz = valid.astype(dtype)
    planes = Planes(
        normal=normal * vz[:, None],
        centroid=centroid * vz[:, None],
        count=count * vz,
        rmse=jnp.sqrt(mse) * vz,
        hull_area=area * vz,
        radius=radius * vz,
        valid=valid,
    )
    return planes, point_plane


def extract_planes(
    points: ArrayLike,
    mask: ArrayLike | None = None,
    viewpoint: ArrayLike | None = None,
    *,
    cell_size: float = 0.05,
    max_cells: int = 512,
    max_planes: int = 16,
    min_cell_points: int = 6,
    mse_threshold: float = 2.5e-5,
    min_plane_points: int = 30,
    n_directions: int = 128,
    refine: int = 2,
    grow_rings: int = 2,
) -> tuple[Planes, jax.Array]:
    """Planes of a point cloud by volumetric AHC (module docstring).

    points: (N, 3); mask: (N,) bool, which points exist (default all); viewpoint: (3,) normals
    point towards it (default the origin). cell_size in the points' unit; mse_threshold in squared
    units (2.5e-5 m^2: 5 mm RMS). Returns (Planes with P = max_planes, point_plane (N,) int32:
    each point's plane slot or -1). refine: 0 (no refinement) or the number of refinement cells per
    extraction cell edge (2, OUR VALUE: the finest at which the wrist camera's 8,192-point clouds
    still fill a jar lid's cells); grow_rings: how many refinement cells the region growing
    reaches beyond a plane's eroded core (2: the eroded ring and one more, OUR VALUE).
    Works under jit / vmap (then values are not checked).
    Raises ValueError on bad shapes, non-finite points or a cloud without valid points.
    """
    if mask is None:
        mask = jnp.ones(jnp.shape(points)[:1], bool)
    if viewpoint is None:
        viewpoint = jnp.zeros(3, jnp.result_type(points, float))
    if _validate.is_concrete(points, mask, viewpoint):
        dims: dict = {}
        p = _validate.array("points", points, ("N", 3), dims=dims)
        m = _validate.array("mask", mask, ("N",), dims=dims, finite=False)
        _validate.array("viewpoint", viewpoint, (3,))
        if not np.any(m):
            raise ValueError("mask: the point cloud has no valid points (expected at least one)")
        del p
    _validate.positive_float("cell_size", cell_size)
    _validate.positive_float("mse_threshold", mse_threshold)
    _validate.positive_int("grow_rings", grow_rings, 0)
    _validate.positive_int("refine", refine, 0)
    for name, val in (
        ("max_cells", max_cells),
        ("max_planes", max_planes),
        ("min_cell_points", min_cell_points),
        ("min_plane_points", min_plane_points),
        ("n_directions", n_directions),
    ):
        _validate.positive_int(name, val, 3 if name == "n_directions" else 1)
    points = jnp.asarray(points)
    if not jnp.issubdtype(points.dtype, jnp.floating):
        points = points.astype(float)
    max_cells = min(int(max_cells), points.shape[0])
    max_planes = min(int(max_planes), max_cells)
    return _extract(
        points,
        jnp.asarray(mask, bool),
        jnp.asarray(viewpoint, points.dtype),
        cell_size=float(cell_size),
        max_cells=max_cells,
        max_planes=max_planes,
        min_cell_points=int(min_cell_points),
        mse_threshold=float(mse_threshold),
        min_plane_points=int(min_plane_points),
        n_directions=int(n_directions),
        refine=int(refine),
        grow_rings=int(grow_rings),
    )


# ---------------------------------------------------------------------------------------------
# Features (Table II)


def plane_feature_names(kind: str = "sap") -> tuple[str, ...]:
    if kind == "sap":
        return (
            "count_1e6",
            "rmse",
            "circleness",
            "plane_distance",
            "alignment",
            "centroid_distance",
            "n_ee_x",
            "n_ee_y",
            "n_ee_z",
            "c_ee_x",
            "c_ee_y",
            "c_ee_z",
            "c_base_x",
            "c_base_y",
            "c_base_z",
        )
    if kind == "rnn":
        return ("c_ee_x", "c_ee_y", "c_ee_z", "n_base_x", "n_base_y", "n_base_z", "c_base_x", "c_base_y", "c_base_z")
    raise ValueError(f"kind: expected 'sap' or 'rnn', got {kind!r}")


def _features(planes: Planes, T_wb, T_we, T_wt, kind):
    n, c = planes.normal, planes.centroid
    R_we = T_we[:3, :3]
    c_ee = _inv_apply(T_we, c)
    c_base = _inv_apply(T_wb, c)
    if kind == "rnn":
        f = jnp.concatenate([c_ee, n @ T_wb[:3, :3], c_base], axis=1)
    else:
        p_wt = T_wt[:3, 3]
        circle = planes.hull_area / jnp.maximum(jnp.pi * planes.radius**2, 1e-12)
        scalars = jnp.stack(
            [
                planes.count / 1e6,
                planes.rmse,
                circle,
                jnp.abs(jnp.sum(n * (p_wt - c), axis=1)),
                n @ T_wt[:3, 0],
                jnp.linalg.norm(c - p_wt, axis=1),
            ],
            axis=1,
        )
        f = jnp.concatenate([scalars, n @ R_we, c_ee, c_base], axis=1)
    return f * planes.valid[:, None].astype(f.dtype)


_features_jit = jax.jit(_features, static_argnames=("kind",))


def plane_features(planes: Planes, T_wb: ArrayLike, T_we: ArrayLike, T_wt: ArrayLike, kind: str = "sap") -> jax.Array:
    """Table II features of each plane -> (P, 15) for kind 'sap', (P, 9) for 'rnn'; zeros where
    invalid. T_wb, T_we, T_wt: (4, 4) base, end-effector and tool-tip poses in the world."""
    plane_feature_names(kind)
    if _validate.is_concrete(planes, T_wb, T_we, T_wt):
        for name, T in (("T_wb", T_wb), ("T_we", T_we), ("T_wt", T_wt)):
            _validate.array(name, T, (4, 4))
        dims: dict = {}
        _validate.array("planes.normal", planes.normal, ("P", 3), dims=dims)
        _validate.array("planes.centroid", planes.centroid, ("P", 3), dims=dims)
        for f in ("count", "rmse", "hull_area", "radius"):
            _validate.array(f"planes.{f}", getattr(planes, f), ("P",), dims=dims)
        _validate.array("planes.valid", planes.valid, ("P",), dims=dims, finite=False)
    return _features_jit(planes, jnp.asarray(T_wb), jnp.asarray(T_we), jnp.asarray(T_wt), kind)


# ---------------------------------------------------------------------------------------------
# Point clouds of simulated scenes

# The six faces of a unit box: (normal axis, sign).
_FACE_AXIS = np.array([0, 0, 1, 1, 2, 2])
_FACE_SIGN = np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0])


def _inside(x, scene: Scene, margin):
    """(N, 3) -> (N, B + C): whether each point is inside or on (within margin) each present solid."""
    b, cy = scene.boxes, scene.cylinders
    lb = jnp.einsum("bji,nbj->nbi", b.rot, x[:, None, :] - b.center[None])
    in_box = jnp.all(jnp.abs(lb) < b.half[None] + margin, axis=-1) & b.present[None]
    lc = jnp.einsum("cji,ncj->nci", cy.rot, x[:, None, :] - cy.center[None])
    in_cyl = (
        (jnp.linalg.norm(lc[..., :2], axis=-1) < cy.radius[None] + margin)
        & (jnp.abs(lc[..., 2]) < cy.half_height[None] + margin)
        & cy.present[None]
    )
    return jnp.concatenate([in_box, in_cyl], axis=1)


@functools.partial(jax.jit, static_argnames=("n_points",))
def _sample(key, scene: Scene, camera, fov, max_range, noise, *, n_points):
    b, cy = scene.boxes, scene.cylinders
    B, C = b.center.shape[0], cy.center.shape[0]
    dtype = b.center.dtype
    # Surface elements: 6 faces per box, then (top, bottom, side) per cylinder.
    ax = jnp.asarray(_FACE_AXIS)
    h = b.half
    face_area = 4 * h[:, (ax + 1) % 3] * h[:, (ax + 2) % 3] * b.present[:, None]  # (B, 6)
    disc = jnp.pi * cy.radius**2
    side = 2 * jnp.pi * cy.radius * 2 * cy.half_height
    cyl_area = jnp.stack([disc, disc, side], 1) * cy.present[:, None]  # (C, 3)
    if camera is not None:
        # Planar elements facing away from the camera would be culled anyway: give them no samples.
        cam_p = camera[:3, 3]
        sgn = jnp.asarray(_FACE_SIGN, dtype)
        face_n = jnp.take(b.rot, ax, axis=2) * sgn  # (B, 3, 6)
        face_c = b.center[:, :, None] + face_n * jnp.take(h, ax, axis=1)[:, None, :]
        face_area = face_area * (jnp.sum(face_n * (cam_p[None, :, None] - face_c), axis=1) > 0)
        axis_c = cy.rot[:, :, 2]
        top_c = cy.center + axis_c * cy.half_height[:, None]
        bot_c = cy.center - axis_c * cy.half_height[:, None]
        up = jnp.sum(axis_c * (cam_p - top_c), axis=1) > 0
        down = jnp.sum(-axis_c * (cam_p - bot_c), axis=1) > 0
        cyl_area = cyl_area * jnp.stack([up, down, jnp.ones_like(up)], 1)
    area = jnp.concatenate([face_area.reshape(-1), cyl_area.reshape(-1)])
    k_el, k_u, k_n = jax.random.split(key, 3)
    el = jax.random.categorical(k_el, jnp.log(jnp.maximum(area, 1e-30)), shape=(n_points,))
    uv = jax.random.uniform(k_u, (n_points, 2), dtype)

    # Box samples.
    bi = jnp.minimum(el // 6, B - 1)
    fi = el % 6
    a0 = ax[fi]
    sign = jnp.asarray(_FACE_SIGN, dtype)[fi]
    local = jnp.zeros((n_points, 3), dtype)
    hb = h[bi]
    idx = jnp.arange(n_points)
    local = local.at[idx, a0].set(sign * hb[idx, a0])
    local = local.at[idx, (a0 + 1) % 3].set((2 * uv[:, 0] - 1) * hb[idx, (a0 + 1) % 3])
    local = local.at[idx, (a0 + 2) % 3].set((2 * uv[:, 1] - 1) * hb[idx, (a0 + 2) % 3])
    nrm_local = jnp.zeros((n_points, 3), dtype).at[idx, a0].set(sign)
    box_x = b.center[bi] + jnp.einsum("nij,nj->ni", b.rot[bi], local)
    box_n = jnp.einsum("nij,nj->ni", b.rot[bi], nrm_local)

    # Cylinder samples.
    ce = jnp.maximum(el - 6 * B, 0)
    ci = jnp.minimum(ce // 3, max(C - 1, 0))
    part = ce % 3
    if C > 0:
        r, hh = cy.radius[ci], cy.half_height[ci]
        rad = r * jnp.sqrt(uv[:, 0])
        ang = 2 * jnp.pi * uv[:, 1]
        cap_z = jnp.where(part == 0, hh, -hh)
        cap = jnp.stack([rad * jnp.cos(ang), rad * jnp.sin(ang), cap_z], 1)
        side_pt = jnp.stack([r * jnp.cos(ang), r * jnp.sin(ang), (2 * uv[:, 0] - 1) * hh], 1)
        cl = jnp.where((part == 2)[:, None], side_pt, cap)
        cn = jnp.where(
            (part == 2)[:, None],
            jnp.stack([jnp.cos(ang), jnp.sin(ang), 0 * ang], 1),
            jnp.stack([0 * ang, 0 * ang, jnp.where(part == 0, 1.0, -1.0)], 1),
        )
        cyl_x = cy.center[ci] + jnp.einsum("nij,nj->ni", cy.rot[ci], cl)
        cyl_n = jnp.einsum("nij,nj->ni", cy.rot[ci], cn)
        is_box = (el < 6 * B)[:, None]
        x = jnp.where(is_box, box_x, cyl_x)
        nrm = jnp.where(is_box, box_n, cyl_n)
    else:
        x, nrm = box_x, box_n
    owner = jnp.where(el < 6 * B, bi, B + ci)

    if camera is None:
        facing = in_view = jnp.ones((n_points,), bool)
    else:
        to_cam = camera[:3, 3] - x
        dist = jnp.linalg.norm(to_cam, axis=1)
        facing = jnp.sum(nrm * to_cam, axis=1) > 0
        in_view = (jnp.sum(-to_cam * camera[:3, 2], axis=1) >= dist * jnp.cos(fov / 2)) & (dist <= max_range)
    inside = _inside(x, scene, 1e-4)
    inside_other = jnp.any(inside & (jnp.arange(B + C)[None] != owner[:, None]), axis=1)
    mask = facing & in_view & ~inside_other & (area.sum() > 0)
    x = x + noise * jax.random.normal(k_n, x.shape, dtype)
    return x, mask


def sample_scene(
    key: ArrayLike,
    scene: Scene,
    n_points: int,
    camera: ArrayLike | None = None,
    *,
    fov: float = 2 * np.pi,
    max_range: float = np.inf,
    noise: float = 0.0,
) -> tuple[jax.Array, jax.Array]:
    """A point cloud of the scene's surfaces seen from ``camera``.

    camera: (4, 4) pose whose z axis is the viewing direction, or None: every surface sample is
    kept (no back-face culling, no view cone). fov: full cone angle (rad);
    max_range: metres; noise: standard deviation of isotropic Gaussian noise.
    With a camera, faces and caps that face away from it get no samples (so more samples land
    on what it sees). Returns (points (n_points, 3), mask (n_points,) bool: visible samples).
    """
    n_points = _validate.positive_int("n_points", n_points)
    if _validate.is_concrete(scene, camera):
        if camera is not None:
            _validate.array("camera", camera, (4, 4))
        if scene.boxes.center.shape[0] == 0:
            raise ValueError("scene.boxes: expected at least one box (the table)")
        dims: dict = {}
        _validate.array("scene.boxes.center", scene.boxes.center, ("B", 3), dims=dims)
        _validate.array("scene.boxes.rot", scene.boxes.rot, ("B", 3, 3), dims=dims)
        _validate.array("scene.boxes.half", scene.boxes.half, ("B", 3), dims=dims)
    _validate.positive_float("fov", fov)
    _validate.positive_float("noise", noise, strict=False)
    camera = None if camera is None else jnp.asarray(camera)
    return _sample(
        key,
        scene,
        camera,
        jnp.asarray(fov, scene.boxes.center.dtype),
        jnp.asarray(max_range, scene.boxes.center.dtype),
        jnp.asarray(noise, scene.boxes.center.dtype),
        n_points=n_points,
    )
