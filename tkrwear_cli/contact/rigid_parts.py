"""Rigid femoral component and tibial tray as analytic surfaces in the solver's frame.

Every piece follows the protocol of :mod:`tkrwear_cli.contact.surfaces`:
``gap_ufl(X) -> (g, n)`` and ``gap_np(X) -> (g, n)``, ``g`` the signed distance from
the rigid surface (> 0 separated, < 0 penetrating) and ``n`` the unit normal of the rigid
surface pointing out of the rigid body (towards the insert).  Each piece also carries
``acts_on``: the :class:`SurfaceTag` of the insert facets it is meant to touch, and a
``name``.  Transforms return new objects (``translated``).

Frame: x = ML (+x medial), y = AP (+y anterior), z = superior, origin on the tray stem
axis in the backside plane z = 0 (see docs/geometry.md).

Femoral condyle
    Each condyle is a two-piece J-curve swept by a coronal circle: in the femur's own
    frame, a *distal* torus (sagittal radius R_d about centre C_d) for flexion angles up
    to ``sagittal_transition_deg`` and a *posterior* torus (radius R_p about
    C_p = C_d + (R_d - R_p) u(theta_t)) beyond it, both with the same coronal (tube)
    radius r and the same ML centre plane.  The two arcs are tangent at the transition
    (C1 profile), their tube-centre circles meet there, so the composite surface and its
    signed distance are continuous.  The closest-point distance to each torus is exact
    (|X - P| - r with P the nearest point of the tube-centre circle), and the piece is
    selected by the side of the line through C_d, C_p and the transition point, which is
    exact for points closer to the surface than R_p: the representation error of the
    analytic surface itself is zero (the *model* error is the J-curve idealisation of the
    real CAD, see docs/geometry.md).  The torus is not trimmed to the condyle's ML band:
    outside it the rigid surface is > 10 mm above the insert for the default design.

    Flexion: rotation by +flexion about +x (the posterior arc comes down onto the insert)
    about the flexion axis (through (y_a, z_a), parallel to x; default the distal centre),
    then the translation ``offset_mm`` (which may be a UFL vector in the weak form).

Tray
    Backside plane z = 0 (normal +z); lock faces as intersections of convex pieces
    (signed distance = max of the pieces' signed distances: exact inside the body and on
    the faces' own normal regions, a lower bound only near the body's edges):
    dovetail rail = {z < h} and the undercut plane, pin = {rho < r} and {z < pin_depth};
    PFC rim = outside the inner rounded-rectangle wall and {z < rim height}.  The
    interference moves the dovetail planes / the rim wall towards the insert by
    ``lock.interference_mm`` so the insert's lock faces start at g = -interference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import ufl

from tkrwear_cli.config.design import KneeDesign
from tkrwear_cli.contact.surfaces import Plane, _as_ufl_vector
from tkrwear_cli.geometry.rotations import rx
from tkrwear_cli.geometry.tags import SurfaceTag


def _u(phi):
    """Unit vector in the y-z plane at sagittal angle phi (0 = distal, > 0 posterior)."""
    return np.array([-math.sin(phi), -math.cos(phi)])



# ----------------------------------------------------------------------------------------
# femur
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FemoralCondyle:
    """One condyle: composite distal/posterior torus (see the module docstring).

    Geometry is stored in the femur frame (= insert frame at 0 deg flexion and zero
    offset); ``flexion_deg``, ``axis_yz`` and ``translation`` place it.
    """

    name: str
    acts_on: int
    x_mm: float  #: ML centre plane of the condyle
    distal_centre_yz: tuple  #: C_d (femur frame)
    radius_distal_mm: float
    radius_posterior_mm: float
    coronal_radius_mm: float
    transition_deg: float
    axis_yz: tuple  #: flexion axis point (y, z), axis parallel to x
    flexion_deg: float = 0.0
    translation: object = (0.0, 0.0, 0.0)

    # -- geometry helpers --
    def pieces(self):
        """[(centre_yz, sagittal radius, (phi_min, phi_max) in rad)] in the femur frame."""
        cd = np.asarray(self.distal_centre_yz, float)
        tt = math.radians(self.transition_deg)
        cp = cd + (self.radius_distal_mm - self.radius_posterior_mm) * _u(tt)
        return [
            (cd, self.radius_distal_mm, (-math.pi / 2, tt)),
            (cp, self.radius_posterior_mm, (tt, math.radians(150.0))),
        ]

    def _split_m(self):
        tt = math.radians(self.transition_deg)
        return np.array([-math.cos(tt), math.sin(tt)])  # v . m > 0  <=>  phi > theta_t

    def _axis3(self):
        return np.array([0.0, float(self.axis_yz[0]), float(self.axis_yz[1])])

    def to_world_np(self, xi: np.ndarray, translation=None) -> np.ndarray:
        t = np.asarray(self.translation if translation is None else translation, float)
        A = self._axis3()
        return (np.asarray(xi, float) - A) @ rx(math.radians(self.flexion_deg)).T + A + t

    # -- numpy --
    def gap_np(self, X: np.ndarray, translation=None):
        X = np.asarray(X, float)
        t = np.asarray(self.translation if translation is None else translation, float)
        Rm = rx(math.radians(self.flexion_deg))
        A = self._axis3()
        xi = (X - A - t) @ Rm + A  # R^T (X - A - t) + A, row vectors
        r = self.coronal_radius_mm
        out = []
        for c, R, _ in self.pieces():
            q = xi[..., 1:] - c
            rho = np.linalg.norm(q, axis=-1)
            P = np.empty_like(xi)
            P[..., 0] = self.x_mm
            P[..., 1:] = c + (R - r) * q / rho[..., None]
            d = xi - P
            dist = np.linalg.norm(d, axis=-1)
            out.append((dist - r, d / dist[..., None]))
        cd = self.pieces()[0][0]
        post = (xi[..., 1:] - cd) @ self._split_m() > 0
        g = np.where(post, out[1][0], out[0][0])
        n = np.where(post[..., None], out[1][1], out[0][1])
        return g, n @ Rm.T

    # -- UFL --
    def gap_ufl(self, X):
        Rm = rx(math.radians(self.flexion_deg))
        Rt = ufl.as_matrix(Rm.T.tolist())
        Rw = ufl.as_matrix(Rm.tolist())
        A = ufl.as_vector(self._axis3().tolist())
        t = _as_ufl_vector(self.translation)
        xi = Rt * (X - A - t) + A
        r = self.coronal_radius_mm
        res = []
        for c, R, _ in self.pieces():
            qy, qz = xi[1] - float(c[0]), xi[2] - float(c[1])
            rho = ufl.sqrt(qy * qy + qz * qz)
            P = ufl.as_vector([self.x_mm, float(c[0]) + (R - r) * qy / rho, float(c[1]) + (R - r) * qz / rho])
            d = xi - P
            dist = ufl.sqrt(ufl.dot(d, d))
            res.append((dist - r, d / dist))
        cd = self.pieces()[0][0]
        m = self._split_m()
        s = (xi[1] - float(cd[0])) * float(m[0]) + (xi[2] - float(cd[1])) * float(m[1])
        post = ufl.gt(s, 0.0)
        g = ufl.conditional(post, res[1][0], res[0][0])
        n = ufl.conditional(post, res[1][1], res[0][1])
        return g, Rw * n

    def translated(self, dx) -> "FemoralCondyle":
        return replace(self, translation=np.asarray(self.translation, float) + np.asarray(dx, float))

    def sagittal_profile(self, n: int = 400, phi_deg=(-60.0, 110.0), translation=None) -> np.ndarray:
        """(n, 3) world points of the condyle's lowest sagittal line (x = x_mm)."""
        lo, hi = (math.radians(a) for a in phi_deg)
        pts = []
        for c, R, (p0, p1) in self.pieces():
            a, b = max(lo, p0), min(hi, p1)
            if b <= a:
                continue
            phi = np.linspace(a, b, n // 2)
            yz = c + R * np.stack([-np.sin(phi), -np.cos(phi)], axis=-1)
            pts.append(np.column_stack([np.full(len(phi), self.x_mm), yz]))
        return self.to_world_np(np.vstack(pts), translation)


def femoral_component(design: KneeDesign, flexion_deg: float = 0.0, offset_mm=(0.0, 0.0, 0.0)) -> list[FemoralCondyle]:
    """[medial, lateral] condyles at ``flexion_deg`` with translation ``offset_mm``.

    At 0 deg and zero offset each condyle's distal point sits on its dish's dwell point
    (single-point contact, gap 0).
    """
    fem, ins = design.femur, design.insert
    Rd = fem.sagittal_radius_distal_mm
    zb = design.dish_bottom_z_mm
    cd = (ins.dwell_point_y_mm, zb + Rd)
    axis = (
        cd[0] if fem.flexion_axis_y_mm is None else fem.flexion_axis_y_mm,
        cd[1] if fem.flexion_axis_z_mm is None else fem.flexion_axis_z_mm,
    )
    s2 = fem.condyle_spacing_mm / 2
    out = []
    for name, x, tag in (("medial", s2, SurfaceTag.ARTICULAR_MEDIAL), ("lateral", -s2, SurfaceTag.ARTICULAR_LATERAL)):
        out.append(
            FemoralCondyle(
                name=f"femur_{name}",
                acts_on=tag,
                x_mm=x,
                distal_centre_yz=cd,
                radius_distal_mm=Rd,
                radius_posterior_mm=fem.sagittal_radius_posterior_mm,
                coronal_radius_mm=fem.coronal_radius_mm,
                transition_deg=fem.sagittal_transition_deg,
                axis_yz=axis,
                flexion_deg=float(flexion_deg),
                translation=offset_mm if not isinstance(offset_mm, (list, tuple)) else tuple(float(v) for v in offset_mm),
            )
        )
    return out


# ----------------------------------------------------------------------------------------
# tray
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TrayPlane(Plane):
    """A :class:`Plane` that knows which insert facets it acts on."""

    acts_on: int = SurfaceTag.BACKSIDE
    name: str = "tray_backside"


@dataclass(frozen=True)
class VerticalCylinder:
    """Solid infinite cylinder about a vertical axis (the rigid pin); PE outside it."""

    centre_xy: tuple
    radius_mm: float

    def gap_np(self, X):
        X = np.asarray(X, float)
        q = X[..., :2] - np.asarray(self.centre_xy, float)
        rho = np.linalg.norm(q, axis=-1)
        n = np.zeros_like(X)
        n[..., :2] = q / rho[..., None]
        return rho - self.radius_mm, n

    def gap_ufl(self, X):
        qx, qy = X[0] - float(self.centre_xy[0]), X[1] - float(self.centre_xy[1])
        rho = ufl.sqrt(qx * qx + qy * qy)
        return rho - self.radius_mm, ufl.as_vector([qx / rho, qy / rho, 0.0])

    def translated(self, dx):
        return replace(self, centre_xy=tuple(np.asarray(self.centre_xy, float) + np.asarray(dx, float)[:2]))


@dataclass(frozen=True)
class RoundedRectWall:
    """Rigid material *outside* a vertical rounded-rectangle wall; PE inside it.

    g = -sdf(x, y) of the rounded rectangle (half sizes ``half_x``, ``half_y`` about
    ``centre_xy``, corner radius ``corner_mm``), n = -grad sdf (pointing inwards).
    """

    centre_xy: tuple
    half_x_mm: float
    half_y_mm: float
    corner_mm: float

    def _q(self, x, y):
        return (abs(x) - (self.half_x_mm - self.corner_mm), abs(y) - (self.half_y_mm - self.corner_mm))

    def gap_np(self, X):
        X = np.asarray(X, float)
        x = X[..., 0] - self.centre_xy[0]
        y = X[..., 1] - self.centre_xy[1]
        qx, qy = self._q(x, y)
        sx, sy = np.where(x >= 0, 1.0, -1.0), np.where(y >= 0, 1.0, -1.0)
        corner = (qx > 0) & (qy > 0)
        qn = np.sqrt(qx**2 + qy**2 + 1e-300)
        sdf = np.where(corner, qn, np.maximum(qx, qy)) - self.corner_mm
        gx = np.where(corner, sx * qx / qn, np.where(qx > qy, sx, 0.0))
        gy = np.where(corner, sy * qy / qn, np.where(qx > qy, 0.0, sy))
        n = np.zeros_like(X)
        n[..., 0], n[..., 1] = -gx, -gy
        return -sdf, n

    def gap_ufl(self, X):
        x = X[0] - float(self.centre_xy[0])
        y = X[1] - float(self.centre_xy[1])
        qx, qy = self._q(x, y)
        sx = ufl.conditional(ufl.ge(x, 0.0), 1.0, -1.0)
        sy = ufl.conditional(ufl.ge(y, 0.0), 1.0, -1.0)
        corner = ufl.And(ufl.gt(qx, 0.0), ufl.gt(qy, 0.0))
        qn = ufl.sqrt(qx * qx + qy * qy + 1e-30)
        xside = ufl.gt(qx, qy)
        sdf = ufl.conditional(corner, qn, ufl.conditional(xside, qx, qy)) - self.corner_mm
        gx = ufl.conditional(corner, sx * qx / qn, ufl.conditional(xside, sx, 0.0))
        gy = ufl.conditional(corner, sy * qy / qn, ufl.conditional(xside, 0.0, sy))
        return -sdf, ufl.as_vector([-gx, -gy, 0.0])

    def translated(self, dx):
        return replace(self, centre_xy=tuple(np.asarray(self.centre_xy, float) + np.asarray(dx, float)[:2]))


@dataclass(frozen=True)
class Intersection:
    """Rigid body = intersection of the pieces' bodies: g = max_i g_i, n of the arg-max."""

    parts: tuple
    acts_on: int
    name: str = ""

    def gap_np(self, X):
        gs, ns = zip(*(p.gap_np(X) for p in self.parts))
        gs = np.stack(gs)
        k = np.argmax(gs, axis=0)
        g = np.take_along_axis(gs, k[None], axis=0)[0]
        n = np.take_along_axis(np.stack(ns), k[None, ..., None], axis=0)[0]
        return g, n

    def gap_ufl(self, X):
        g, n = self.parts[0].gap_ufl(X)
        for p in self.parts[1:]:
            gi, ni = p.gap_ufl(X)
            c = ufl.gt(gi, g)
            g, n = ufl.conditional(c, gi, g), ufl.conditional(c, ni, n)
        return g, n

    def translated(self, dx):
        return replace(self, parts=tuple(p.translated(dx) for p in self.parts))


def tray(design: KneeDesign) -> list:
    """Rigid tray pieces: [backside plane, lock pieces...], each with ``acts_on``."""
    ins, lock = design.insert, design.lock
    W, D = ins.insert_ml_width_mm, ins.insert_ap_depth_mm
    d = float(lock.interference_mm)
    out = [TrayPlane(point=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0), acts_on=SurfaceTag.BACKSIDE, name="tray_backside")]
    if lock.kind == "dovetail":
        h = lock.rail_height_mm
        e = h * math.tan(math.radians(lock.undercut_deg))
        xr = W / 2 - lock.rail_width_mm
        L = math.hypot(h, e)
        for sgn, side, tag in ((1.0, "medial", SurfaceTag.LOCK_DOVETAIL_MEDIAL), (-1.0, "lateral", SurfaceTag.LOCK_DOVETAIL_LATERAL)):
            n = np.array([-sgn * h / L, 0.0, -e / L])
            p0 = np.array([sgn * (xr + e), 0.0, 0.0]) + (d - lock.rail_clearance_mm) * n
            top = Plane(point=(0.0, 0.0, h), normal=(0.0, 0.0, 1.0))
            wall = Plane(point=tuple(p0), normal=tuple(n))
            out.append(Intersection(parts=(top, wall), acts_on=tag, name=f"tray_rail_{side}"))
        pin = VerticalCylinder(centre_xy=(0.0, lock.pin_y_mm),
                               radius_mm=lock.pin_diameter_mm / 2 - lock.pin_clearance_mm)
        cap = Plane(point=(0.0, 0.0, lock.pin_depth_mm), normal=(0.0, 0.0, 1.0))
        out.append(Intersection(parts=(pin, cap), acts_on=SurfaceTag.LOCK_PIN, name="tray_pin"))
    else:
        w, h = lock.rim_width_mm, lock.rim_height_mm
        wall = RoundedRectWall(
            centre_xy=(0.0, 0.0),
            half_x_mm=W / 2 - w - d,
            half_y_mm=D / 2 - w - d,
            corner_mm=ins.outline_corner_radius_mm - w - d,
        )
        top = Plane(point=(0.0, 0.0, h), normal=(0.0, 0.0, 1.0))
        out.append(Intersection(parts=(wall, top), acts_on=SurfaceTag.LOCK_RIM, name="tray_rim"))
    return out
