"""Exact closest-point search on a closed triangle surface, and the sign of the distance.

The numerics behind :class:`tkrwear_cli.contact.triangulated.TriangulatedSurface` (its module
docstring states the algorithm): Ericson's point-triangle closest point, consistent
orientation of the triangles, the size-class centroid trees with the certified search bound,
and Baerentzen & Aanaes' angle-weighted pseudo-normals. Pure NumPy/SciPy; lengths in mm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components
from scipy.spatial import cKDTree

from tkrwear_cli.errors import TkrwearError

_BARY_TOL = 1e-10  #: barycentric coordinate below which P is on an edge / at a vertex
_K0 = 8  #: initial number of centroids tested per size class
_CHUNK_PAIRS = 400_000  #: point-triangle pairs evaluated at once (memory bound)


# ----------------------------------------------------------------------------------------
# exact point-triangle closest point (vectorised)
# ----------------------------------------------------------------------------------------
def closest_point_barycentric(P: np.ndarray, A: np.ndarray, B: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Barycentric coordinates (k, 3) of the point of triangle ABC closest to P (all (k, 3)).

    Ericson, *Real-Time Collision Detection* 5.1.5: Voronoi regions of the vertices, the
    edges and the face, tested in that order (the first region that applies wins).
    """
    ab, ac = B - A, C - A
    ap, bp, cp = P - A, P - B, P - C
    d1, d2 = np.einsum("ij,ij->i", ab, ap), np.einsum("ij,ij->i", ac, ap)
    d3, d4 = np.einsum("ij,ij->i", ab, bp), np.einsum("ij,ij->i", ac, bp)
    d5, d6 = np.einsum("ij,ij->i", ab, cp), np.einsum("ij,ij->i", ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    k = len(P)
    bary = np.empty((k, 3))
    done = np.zeros(k, bool)

    def put(mask, l0, l1, l2):
        m = mask & ~done
        if m.any():
            bary[m, 0] = l0[m] if isinstance(l0, np.ndarray) else l0
            bary[m, 1] = l1[m] if isinstance(l1, np.ndarray) else l1
            bary[m, 2] = l2[m] if isinstance(l2, np.ndarray) else l2
            done[m] = True

    with np.errstate(divide="ignore", invalid="ignore"):
        put((d1 <= 0) & (d2 <= 0), 1.0, 0.0, 0.0)  # vertex A
        put((d3 >= 0) & (d4 <= d3), 0.0, 1.0, 0.0)  # vertex B
        t = d1 / (d1 - d3)
        put((vc <= 0) & (d1 >= 0) & (d3 <= 0), 1.0 - t, t, 0.0)  # edge AB
        put((d6 >= 0) & (d5 <= d6), 0.0, 0.0, 1.0)  # vertex C
        t = d2 / (d2 - d6)
        put((vb <= 0) & (d2 >= 0) & (d6 <= 0), 1.0 - t, 0.0, t)  # edge AC
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        put((va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0), 0.0, 1.0 - t, t)  # edge BC
        den = va + vb + vc
        v, w = vb / den, vc / den
        put(np.ones(k, bool), 1.0 - v - w, v, w)  # face interior
    bad = ~np.isfinite(bary).all(axis=1)  # degenerate triangle slipped through: use vertex A
    if bad.any():
        bary[bad] = (1.0, 0.0, 0.0)
    return bary


# ----------------------------------------------------------------------------------------
# mesh topology helpers
# ----------------------------------------------------------------------------------------
def _edges(tris: np.ndarray):
    """Undirected edge ids per triangle corner edge (e0 = v0v1, e1 = v1v2, e2 = v2v0)."""
    he = np.stack([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]], axis=1).reshape(-1, 2)
    key = np.sort(he, axis=1)
    uniq, inv, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    forward = he[:, 0] < he[:, 1]
    return uniq, inv.reshape(-1, 3), counts, forward.reshape(-1, 3)


def _orient_consistently(vertices: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Flip triangles so that every manifold edge is used once in each direction, and each
    connected shell has a positive enclosed volume (outward normals)."""
    tris = tris.copy()
    m = len(tris)
    _, tri_edge, counts, fwd = _edges(tris)
    e = tri_edge.ravel()
    t = np.repeat(np.arange(m), 3)
    f = fwd.ravel()
    order = np.argsort(e, kind="stable")
    e_s, t_s, f_s = e[order], t[order], f[order]
    two = counts[e_s] == 2
    e_s, t_s, f_s = e_s[two], t_s[two], f_s[two]
    a, b = t_s[0::2], t_s[1::2]
    rel = (f_s[0::2] == f_s[1::2]).astype(np.int8)  # 1: the neighbour must be flipped relative
    if rel.any():
        g = coo_matrix((np.ones(len(a)), (a, b)), shape=(m, m)).tocsr()
        ncomp, labels = connected_components(g, directed=False)
        pred = np.full(m, -1)
        for c in range(ncomp):
            root = int(np.flatnonzero(labels == c)[0])
            _, p = breadth_first_order(g, root, directed=False, return_predecessors=True)
            sel = labels == c
            pred[sel] = np.where(p[sel] < 0, np.flatnonzero(sel), p[sel])
        # relation of each triangle to its BFS predecessor (lookup by sorted pair key)
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        keys = lo.astype(np.int64) * m + hi
        ks = np.argsort(keys)
        keys, rel_s = keys[ks], rel[ks]
        node = np.arange(m)
        q = np.minimum(node, pred).astype(np.int64) * m + np.maximum(node, pred)
        pos = np.clip(np.searchsorted(keys, q), 0, len(keys) - 1)
        par = np.where((pred != node) & (keys[pos] == q), rel_s[pos], 0).astype(np.int8)
        anc = pred.copy()
        while not np.all(anc[anc] == anc):  # pointer jumping: parity of the path to the root
            par = par ^ par[anc]
            anc = anc[anc]
        flip = par.astype(bool)
        tris[flip] = tris[flip][:, [0, 2, 1]]
    else:
        g = coo_matrix((np.ones(len(a)), (a, b)), shape=(m, m)).tocsr()
        ncomp, labels = connected_components(g, directed=False)
    v = vertices[tris]
    vol = np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])) / 6.0
    shell_vol = np.bincount(labels, weights=vol, minlength=ncomp)
    neg = shell_vol[labels] < 0
    tris[neg] = tris[neg][:, [0, 2, 1]]
    return tris


@dataclass(frozen=True, eq=False)
class _Geometry:
    """Derived, immutable data of one triangle set (shared by all poses and pieces)."""

    vertices: np.ndarray
    triangles: np.ndarray
    face_normals: np.ndarray
    vertex_normals: np.ndarray
    edge_normals: np.ndarray
    tri_edges: np.ndarray
    centroids: np.ndarray
    rho: np.ndarray  #: max centroid-vertex distance per triangle
    r_enclosing: np.ndarray  #: radius of the smallest enclosing circle per triangle
    boundary_edges: int
    nonmanifold_edges: int
    inconsistent_edges: int
    diagonal: float

    @staticmethod
    def build(vertices: np.ndarray, triangles: np.ndarray) -> "_Geometry":
        V, T = vertices, triangles
        p = V[T]
        cr = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
        area2 = np.linalg.norm(cr, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            fn = np.where(area2[:, None] > 0, cr / area2[:, None], 0.0)
        # angle-weighted vertex pseudo-normals
        vn = np.zeros_like(V)
        for i in range(3):
            e1 = p[:, (i + 1) % 3] - p[:, i]
            e2 = p[:, (i + 2) % 3] - p[:, i]
            ang = np.arctan2(np.linalg.norm(np.cross(e1, e2), axis=1), np.einsum("ij,ij->i", e1, e2))
            for c in range(3):
                vn[:, c] += np.bincount(T[:, i], weights=ang * fn[:, c], minlength=len(V))
        vn /= np.maximum(np.linalg.norm(vn, axis=1), 1e-300)[:, None]
        # edge pseudo-normals (sum of the adjacent face normals)
        _, tri_edge, counts, fwd = _edges(T)
        ne = len(counts)
        en = np.zeros((ne, 3))
        for c in range(3):
            en[:, c] = np.bincount(tri_edge.ravel(), weights=np.repeat(fn[:, c], 3), minlength=ne)
        en /= np.maximum(np.linalg.norm(en, axis=1), 1e-300)[:, None]
        # orientation check: both uses of a manifold edge must run in opposite directions
        nfwd = np.bincount(tri_edge.ravel(), weights=fwd.ravel().astype(float), minlength=ne)
        inconsistent = int(np.sum((counts == 2) & (nfwd != 1)))
        cen = p.mean(axis=1)
        rho = np.linalg.norm(p - cen[:, None, :], axis=2).max(axis=1)
        # smallest enclosing circle: circumradius if non-obtuse, else half the longest edge
        L = np.stack([np.linalg.norm(p[:, (i + 1) % 3] - p[:, (i + 2) % 3], axis=1) for i in range(3)], axis=1)
        L2 = np.sort(L**2, axis=1)
        obtuse = L2[:, 2] >= L2[:, 0] + L2[:, 1]
        with np.errstate(invalid="ignore", divide="ignore"):
            circ = np.where(area2 > 0, L.prod(axis=1) / (2.0 * area2), np.inf)
        r_enc = np.where(obtuse, 0.5 * np.sqrt(L2[:, 2]), circ)
        for a in (V, T, fn, vn, en, tri_edge, cen, rho, r_enc):
            a.setflags(write=False)
        return _Geometry(
            vertices=V, triangles=T, face_normals=fn, vertex_normals=vn, edge_normals=en,
            tri_edges=tri_edge, centroids=cen, rho=rho, r_enclosing=r_enc,
            boundary_edges=int(np.sum(counts == 1)), nonmanifold_edges=int(np.sum(counts > 2)),
            inconsistent_edges=inconsistent,
            diagonal=float(np.linalg.norm(V.max(axis=0) - V.min(axis=0))) if len(V) else 0.0,
        )

    @property
    def closed(self) -> bool:
        return self.boundary_edges == 0 and self.nonmanifold_edges == 0 and self.inconsistent_edges == 0


@dataclass(frozen=True, eq=False)
class _Index:
    """Size-classed centroid trees over a subset ``ids`` of the triangles."""

    ids: np.ndarray
    classes: tuple  #: ((tri ids, cKDTree, rho_max), ...)

    @staticmethod
    def build(geo: _Geometry, ids: np.ndarray) -> "_Index":
        p = geo.vertices[geo.triangles[ids]]
        area2 = np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
        ids = ids[area2 > 0]  # zero-area triangles: covered by their neighbours' edges
        if len(ids) == 0:
            raise TkrwearError("triangulated surface: no triangle with a non-zero area")
        rho = geo.rho[ids]
        lev = np.floor(np.log2(rho / rho.min())).astype(int)
        classes = []
        for lv in np.unique(lev):
            sel = ids[lev == lv]
            classes.append((sel, cKDTree(geo.centroids[sel]), float(geo.rho[sel].max())))
        return _Index(ids=ids, classes=tuple(classes))


def _test_candidates(geo, x, pc, tri, mask, best_d2, best_t, best_b):
    """Exact distances of points ``pc`` to candidate triangles ``tri`` (p, k) where ``mask``;
    keeps the best per point in (best_d2, best_t, best_b)."""
    V, T = geo.vertices, geo.triangles
    r, c = np.nonzero(mask)
    if len(r) == 0:
        return
    tt = tri[r, c]
    P = x[pc[r]]
    tv = V[T[tt]]
    b = closest_point_barycentric(P, tv[:, 0], tv[:, 1], tv[:, 2])
    q = np.einsum("ij,ijk->ik", b, tv)
    d2 = np.full(mask.shape, np.inf)
    d2[r, c] = np.einsum("ij,ij->i", P - q, P - q)
    j = np.argmin(d2, axis=1)
    row = np.arange(len(pc))
    dmin = d2[row, j]
    better = dmin < best_d2[pc]
    if not better.any():
        return
    flat = np.full(mask.shape, -1, np.int64)
    flat[r, c] = np.arange(len(r))
    k = flat[row[better], j[better]]
    sel = pc[better]
    best_d2[sel] = dmin[better]
    best_t[sel] = tt[k]
    best_b[sel] = b[k]


def _disc_lower_bound(geo, xp, tri):
    """Lower bound of |X - T|: distance from X to the disc of radius rho_T about the
    centroid in the triangle's plane (the disc contains the triangle)."""
    dv = xp[:, None, :] - geo.centroids[tri]
    nrm = geo.face_normals[tri]
    h = np.einsum("pkj,pkj->pk", dv, nrm)
    s2 = np.maximum(np.einsum("pkj,pkj->pk", dv, dv) - h * h, 0.0)
    lat = np.maximum(np.sqrt(s2) - geo.rho[tri], 0.0)
    return np.sqrt(h * h + lat * lat)


def _closest(geo: _Geometry, index: _Index, x: np.ndarray):
    """Exact closest point of the triangle subset to each row of x.

    Pass 1: the ``_K0`` nearest centroids of every size class give an upper bound d*.
    Pass 2: per class, the centroids within ``d* + rho_class`` are counted
    (``query_ball_point(return_length=True)``) and, for the points with more than were
    tested, exactly that many nearest centroids are fetched; a candidate is tested only if
    its lower bound (the distance to the disc of radius rho_T about its centroid in its
    plane, which contains it) is below the current d*.  No triangle closer
    than the final d* can be missed (it has a point within d* of X, so its centroid is
    within d* + rho_T <= d* + rho_class).

    Returns (distance, closest point, triangle id, barycentric coordinates)."""
    npts = len(x)
    best_d2 = np.full(npts, np.inf)
    best_t = np.zeros(npts, np.int64)
    best_b = np.zeros((npts, 3))
    allpts = np.arange(npts)
    kth = []
    for ids, tree, _ in index.classes:  # pass 1
        kk = min(_K0, len(ids))
        kv = np.empty(npts)
        step = max(1, _CHUNK_PAIRS // kk)
        for s in range(0, npts, step):
            pc = allpts[s : s + step]
            dd, ii = tree.query(x[pc], k=kk)
            if kk == 1:
                dd, ii = dd[:, None], ii[:, None]
            kv[s : s + step] = dd[:, -1]
            tri = ids[ii]
            first = np.zeros(ii.shape, bool)
            first[:, 0] = True
            _test_candidates(geo, x, pc, tri, first, best_d2, best_t, best_b)
            if kk > 1:
                mask = _disc_lower_bound(geo, x[pc], tri) < np.sqrt(best_d2[pc])[:, None]
                mask[:, 0] = False
                _test_candidates(geo, x, pc, tri, mask, best_d2, best_t, best_b)
        kth.append((kk, kv))
    for (ids, tree, rho_c), (kk, kv) in zip(index.classes, kth):  # pass 2
        if kk >= len(ids):
            continue
        pts = np.flatnonzero(kv <= np.sqrt(best_d2) + rho_c)
        if len(pts) == 0:
            continue
        cnt = tree.query_ball_point(x[pts], np.sqrt(best_d2[pts]) + rho_c, return_length=True)
        more = cnt > kk
        pts, cnt = pts[more], cnt[more]
        if len(pts) == 0:
            continue
        kneed = 2 ** np.ceil(np.log2(cnt)).astype(int)
        for k in np.unique(kneed):
            grp = pts[kneed == k]
            k = int(min(k, len(ids)))
            step = max(1, _CHUNK_PAIRS // k)
            for s in range(0, len(grp), step):
                pc = grp[s : s + step]
                dd, ii = tree.query(x[pc], k=k)
                if k == 1:
                    dd, ii = dd[:, None], ii[:, None]
                ok = np.isfinite(dd)
                ii = np.where(ok, ii, 0)
                tri = ids[ii]
                mask = ok & (dd - geo.rho[tri] < np.sqrt(best_d2[pc])[:, None])
                mask &= _disc_lower_bound(geo, x[pc], tri) < np.sqrt(best_d2[pc])[:, None]
                _test_candidates(geo, x, pc, tri, mask, best_d2, best_t, best_b)
    q = np.einsum("ij,ijk->ik", best_b, geo.vertices[geo.triangles[best_t]])
    return np.sqrt(best_d2), q, best_t, best_b


def _pseudo_normal(geo: _Geometry, tri: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """Pseudo-normal of the closest feature (face / edge / vertex) read from barycentrics."""
    nz = bary > _BARY_TOL
    cnt = nz.sum(axis=1)
    N = geo.face_normals[tri].copy()
    e = cnt == 2
    if e.any():
        j = np.argmin(bary[e], axis=1)  # the zero coordinate: the edge opposite vertex j
        N[e] = geo.edge_normals[geo.tri_edges[tri[e], (j + 1) % 3]]
    v = cnt <= 1
    if v.any():
        j = np.argmax(bary[v], axis=1)
        N[v] = geo.vertex_normals[geo.triangles[tri[v], j]]
    return N
