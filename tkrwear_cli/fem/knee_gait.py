"""Deformable PE insert between a rigid two-condyle femur and a rigid tray through a gait cycle.

Seed thesis 3.2.1 / 3.3 (docs/knee_gait.md). Frame: the tray frame of docs/geometry.md
(x medial, y anterior, z superior, origin = tray reference point on the stem axis in the
backside plane). The tray is fixed; the prescribed relative motions of ISO 14243-3 are
applied to the femur instead (equivalent relative kinematics):

* the tray's AP displacement ``a`` (+ anterior) relative to the femur  ->  femur translation
  ``-a`` along y;
* the tray's IE rotation ``r`` (deg, + about +z) about its stem axis  ->  femur rotation
  ``-r`` about the z axis through the origin;
* flexion: rotation of the femur by +flexion about +x through its flexion axis;
* axial position and ab/adduction are free: each condyle's depth ``d_c`` (downward
  translation, mm) is an unknown, and two equations close the system: the total vertical
  contact force on the femur equals the ISO axial force F(t), and the moment of the vertical
  contact forces about the AP line through the load point (x = +offset x tray width,
  medial) is zero. (Two independent vertical translations of the condyles stand in for the
  femur's small ab/adduction rotation; the error is of order the rotation squared.)

Femur pose of condyle c: X = Rz(psi) [Rx(phi) (xi - A) + A + (0, ty, -d_c)], with
psi = -IE, phi = flexion, ty = -AP, xi a point of the condyle at 0 deg and zero offset
(``femoral_component(design, 0, 0)``) and A the flexion axis.

The insert has no Dirichlet condition: it is held by frictional penalty contact on the
backside plane and the lock faces (dovetail rails and pin, or the PFC rim), with the
lock interference as an initial overclosure ramped in during the seating pre-steps.
Penalty contact with vertex quadrature on the contact facets (node-to-surface), with the
pressure active from a gap of ``G_ACT`` = 1e-6 mm (so a seated backside, g = 0, is active
from the start), regularised Coulomb friction on the slip increment since the last
converged (sub)step. Unknowns (u, d_medial, d_lateral) by the bordered Newton of
:mod:`tkrwear_cli.fem.bordered`.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import ufl
from dolfinx import fem
from mpi4py import MPI

from tkrwear_cli.config.knee import KneeRunConfig
from tkrwear_cli.contact.penalty import nodal_contact_state, tangential_slip
from tkrwear_cli.contact.surfaces import Plane
from tkrwear_cli.errors import ConvergenceError
from tkrwear_cli.fem.bordered import BorderedNewton, BorderedResult, decreasing_root_step
from tkrwear_cli.fem.mandel import strain_mandel, tangent_matrix
from tkrwear_cli.fem.quadrature_material import QuadratureMaterial
from tkrwear_cli.fem.surface import SurfaceSampler
from tkrwear_cli.geometry.rigid_parts import Intersection, RoundedRectWall, femoral_component, tray
from tkrwear_cli.geometry.tags import SurfaceTag
from tkrwear_cli.loading.gait import iso14243_3
from tkrwear_cli.materials.registry import make_material

G_ACT = 1e-6  #: mm, gap below which the penalty is active (seated faces at g = 0 are active)
LOCK_TAGS = (SurfaceTag.LOCK_DOVETAIL_MEDIAL, SurfaceTag.LOCK_DOVETAIL_LATERAL, SurfaceTag.LOCK_PIN,
             SurfaceTag.LOCK_RIM)
ML_TOL = 5e-6  #: |G3| <= ML_TOL x F: the femur's ML force equilibrium (free ML)
ML_MAX_EVALUATIONS = 25  #: equilibrium solves per (sub)step in the search for the ML position
ML_SEARCH_TOL = 1e-3  #: x F: equilibrium tolerance of the ML search's evaluations while |G3| > ML_NEAR x F
ML_NEAR = 1e-2  #: x F: below this |G3|, the joint Newton on all unknowns finishes the ML search
ML_SEARCH_MAX_IT = 15  #: Newton iterations of one ML search evaluation before it retreats
ML_MAX_RETREATS = 3  #: failed ML search evaluations (each retreats halfway) before the step is cut back
ML_FINISH_MAX_IT = 8  #: iterations of the joint Newton on (u, depths, t_x) that finishes the ML search
ML_MAX_STEP_MM = 0.5  #: largest ML move (mm) of one evaluation while the root is not bracketed
CHANNELS = ("flexion_deg", "axial_force_n", "ap_displacement_mm", "ie_rotation_deg")


# ----------------------------------------------------------------------------------------
# rigid-body poses
# ----------------------------------------------------------------------------------------
def _rz_np(psi):
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rx_np(phi):
    c, s = math.cos(phi), math.sin(phi)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rz_ufl(psi):
    c, s = ufl.cos(psi), ufl.sin(psi)
    return ufl.as_matrix([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rx_ufl(phi):
    c, s = ufl.cos(phi), ufl.sin(phi)
    return ufl.as_matrix([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


@dataclass(frozen=True)
class Kinematics:
    """Relative knee motion of one (sub)step in ISO 14243-3 channels (tray relative to femur)."""

    flexion_deg: float
    axial_force_n: float
    ap_displacement_mm: float
    ie_rotation_deg: float

    def lerp(self, other: "Kinematics", f: float) -> "Kinematics":
        return Kinematics(*((1 - f) * a + f * b for a, b in zip(asdict(self).values(), asdict(other).values())))

    @property
    def psi(self):  # femur rotation about z (rad)
        return -math.radians(self.ie_rotation_deg)

    @property
    def phi(self):  # femur flexion (rad)
        return math.radians(self.flexion_deg)

    @property
    def ty(self):  # femur AP translation (mm)
        return -self.ap_displacement_mm


class PosedCondyle:
    """A condyle at 0 deg / zero offset placed by (psi, phi, ty, depth, tx) (UFL or NumPy).

    ``tx`` is the femur's ML translation (mm, + medial), common to both condyles.
    """

    def __init__(self, base):
        self.base = base
        self.name, self.acts_on = base.name, base.acts_on
        self.A = np.array([0.0, float(base.axis_yz[0]), float(base.axis_yz[1])])

    def to_femur_ufl(self, X, psi, phi, ty, depth, tx=0.0):
        A = ufl.as_vector(self.A.tolist())
        t = ufl.as_vector([tx, ty, -depth])
        return ufl.transpose(_rx_ufl(phi)) * (ufl.transpose(_rz_ufl(psi)) * X - A - t) + A

    def to_world_ufl(self, xi, psi, phi, ty, depth, tx=0.0):
        A = ufl.as_vector(self.A.tolist())
        t = ufl.as_vector([tx, ty, -depth])
        return _rz_ufl(psi) * (_rx_ufl(phi) * (xi - A) + A + t)

    def gap_ufl(self, X, psi, phi, ty, depth, tx=0.0):
        g, n0 = self.base.gap_ufl(self.to_femur_ufl(X, psi, phi, ty, depth, tx))
        return g, _rz_ufl(psi) * (_rx_ufl(phi) * n0)

    def to_femur_np(self, X, psi, phi, ty, depth, tx=0.0):
        t = np.array([tx, ty, -depth])
        return ((X @ _rz_np(psi)) - self.A - t) @ _rx_np(phi) + self.A

    def to_world_np(self, xi, psi, phi, ty, depth, tx=0.0):
        t = np.array([tx, ty, -depth])
        return ((xi - self.A) @ _rx_np(phi).T + self.A + t) @ _rz_np(psi).T

    def gap_np(self, X, psi, phi, ty, depth, tx=0.0):
        g, n0 = self.base.gap_np(self.to_femur_np(X, psi, phi, ty, depth, tx))
        return g, n0 @ (_rz_np(psi) @ _rx_np(phi)).T

    def rigid_increment_np(self, X, pose_old, pose_new):
        """X - (position at the old pose of the femur point now at X), (n, 3)."""
        xi = self.to_femur_np(X, *pose_new)
        return X - self.to_world_np(xi, *pose_old)


def _penalty_traction(g, n, u, u_old, dc, k_n, mu, eps):
    """Penalty + regularised Coulomb (law of contact/penalty.py), active for g < G_ACT."""
    p = k_n * ufl.conditional(ufl.lt(g, G_ACT), G_ACT - g, 0.0)
    t = p * n
    if mu > 0:
        s_t = tangential_slip(u, u_old, n, dc)
        t = t - mu * p * s_t / ufl.sqrt(ufl.dot(s_t, s_t) + eps**2)
    return t


def _tray_gap_ufl(piece, X, ramp, interference):
    """Gap of a tray piece with its interference offset scaled by ``ramp`` (0 -> none, 1 -> full)."""
    if not isinstance(piece, Intersection) or interference == 0.0:
        return piece.gap_ufl(X)
    gs = []
    for p in piece.parts:
        gi, ni = p.gap_ufl(X)
        shifted = isinstance(p, RoundedRectWall) or (isinstance(p, Plane) and abs(float(p._n()[0])) > 1e-12)
        gs.append((gi + (1.0 - ramp) * interference if shifted else gi, ni))
    g, n = gs[0]
    for gi, ni in gs[1:]:
        c = ufl.gt(gi, g)
        g, n = ufl.conditional(c, gi, g), ufl.conditional(c, ni, n)
    return g, n


# ----------------------------------------------------------------------------------------
# records
# ----------------------------------------------------------------------------------------
@dataclass
class FrameRecord:
    """Figures of one converged gait frame."""

    cycle: int
    frame: int
    percent: float
    flexion_deg: float
    axial_force_n: float
    ap_displacement_mm: float
    ie_rotation_deg: float
    depth_medial_mm: float
    depth_lateral_mm: float
    ml_translation_mm: float  #: femur ML position found by equilibrium (+ medial)
    ml_force_residual_n: float  #: ML contact force on the femur (0 at equilibrium: ML is free)
    femur_force_n: float  #: vertical contact force on the femur (= F at equilibrium)
    force_residual_n: float  #: femur_force - F
    moment_residual_nmm: float  #: moment of the vertical forces about the AP line through the load point
    residual_norm_n: float  #: |R| of the insert's weak residual
    tray_force_n: float  #: vertical force of the tray (backside + locks) on the insert
    medial_force_n: float
    lateral_force_n: float
    medial_share: float
    max_pressure_articular_mpa: float
    max_pressure_backside_mpa: float
    backside_contact_area_mm2: float
    ap_micromotion_medial_um: float  #: insert AP motion at the medial posterior distal edge, rel. to the tray
    ap_micromotion_lateral_um: float
    ml_micromotion_um: float  #: ML motion at the most lateral distal point
    ie_micromotion_deg: float  #: IE rotation of the insert (least squares over the backside nodes)
    max_plastic_strain: float
    newton_iterations: int
    substeps: int
    cutbacks: int
    wall_s: float
    predictor: str = ""  #: the Newton start taken for the frame's last sub-step (see ``KneeGaitModel.predict``)

    def summary(self) -> dict:
        return dict(self.__dict__)


@dataclass
class CycleSummary:
    cycle: int
    peak_cumulative_um: float
    mean_cumulative_um: float
    relative_change: float | None
    ap_range_medial_um: float
    ap_range_lateral_um: float
    ap_max_medial_um: float
    ap_max_lateral_um: float
    ml_range_um: float
    ie_range_deg: float
    newton_iterations: int
    wall_s: float
    #: wall time of the cycle by solver phase (s): residual, tangent, factor_solve (see BorderedNewton.timing)
    time_split_s: dict = field(default_factory=dict)


@dataclass
class KneeGaitResult:
    records: list = field(default_factory=list)
    cycles: list = field(default_factory=list)
    fields: dict = field(default_factory=dict)  #: last cycle, {"articular": {...}, "backside": {...}}
    cumulative_micromotion_mm: np.ndarray | None = None  #: last cycle, per backside node
    preconditioning_converged: bool = False
    error: ConvergenceError | None = None
    dofs: int = 0
    k_n: float = 0.0
    seating: list = field(default_factory=list)
    resumed_from: dict | None = None  #: {"cycle", "frame"} where a checkpointed run continued
    warm_started: bool = False  #: started from another run's ``final_state`` (no seating)
    #: the committed state after the last cycle, the last cycle's frame states and peak: pass it as
    #: ``warm_start`` to continue on a mesh of the same topology (a worn insert)
    final_state: dict | None = None

    @property
    def converged(self) -> bool:
        return self.error is None


# ----------------------------------------------------------------------------------------
# model
# ----------------------------------------------------------------------------------------
class KneeGaitModel:
    """Forms, unknowns and solver of the insert between femur and tray; built once."""

    def __init__(self, cfg: KneeRunConfig, msh_path, *, degree: int = 1, comm=MPI.COMM_WORLD,
                 prefix: str = "tkw_knee_", allow_p2: bool = False):
        import dolfinx.io.gmsh as dgmsh

        from tkrwear_cli.geometry.gmsh_session import gmsh_session

        if degree != 1 and not allow_p2:
            raise ValueError(
                f"knee gait solver: degree {degree} is not verified (vertex-quadrature contact puts all "
                "contact force on vertex nodes; P2 gave a 45 % larger femur approach than P1 at h = 1.4 "
                "and 2.5 mm); use degree=1, or allow_p2=True for experiments")
        self.cfg = cfg
        with gmsh_session("read") as gmsh:
            if comm.rank == 0:
                gmsh.open(str(msh_path))
            md = dgmsh.model_to_mesh(gmsh.model, comm, 0, gdim=3)
        self.msh, ft = md.mesh, md.facet_tags
        msh = self.msh
        self.comm = comm
        self.material = make_material(cfg.material.name)
        E = float(getattr(self.material, "E_mpa", None) or self.material.E_inst_mpa)
        self.V = fem.functionspace(msh, ("Lagrange", degree, (3,)))
        self.V1 = fem.functionspace(msh, ("Lagrange", 1, (3,)))
        self.u = fem.Function(self.V, name="displacement_mm")
        self.u_old = fem.Function(self.V)
        self.qm = QuadratureMaterial(self.material, self.u)
        #: time of one frame (s): the viscoelastic update integrates over step_len x this
        self.frame_dt_s = cfg.gait.cycle_time_s / cfg.gait.n_frames
        self.qm.dt_s = self.frame_dt_s
        self.dofs = self.V.dofmap.index_map.size_global * 3
        h_c = cfg.mesh.size_contact_mm
        self.k_n = cfg.contact.penalty_factor * E / h_c
        eps = cfg.contact.slip_regularisation_mm
        mu_a, mu_b = cfg.contact.articular_friction, cfg.contact.backside_friction
        self.mu_a, self.mu_b, self.eps = mu_a, mu_b, eps
        C = lambda v: fem.Constant(msh, float(v))  # noqa: E731
        # pose constants: now (psi, phi, ty) and at the last converged state
        self.c_psi, self.c_phi, self.c_ty = C(0), C(0), C(0)
        self.c_psi0, self.c_phi0, self.c_ty0 = C(0), C(0), C(0)
        #: the bordered unknowns: medial and lateral condyle depth (mm, down), femur ML translation (mm, + medial)
        self.c_par = [C(0), C(0), C(0)]
        self.c_par0 = [C(0), C(0), C(0)]
        self.c_depth = self.c_par[:2]
        self.c_ramp = C(1.0)
        self.condyles = [PosedCondyle(c) for c in femoral_component(cfg, 0.0, (0.0, 0.0, 0.0))]
        self.tray_pieces = tray(cfg)
        self.interference = float(cfg.lock.interference_mm)
        W = cfg.tray.tray_ml_width_mm
        self.x_load = cfg.gait.axial_offset_medial_fraction * W

        md_v = {"quadrature_degree": 1, "quadrature_rule": "vertex"}
        ds = ufl.Measure("ds", domain=msh, subdomain_data=ft, metadata=md_v)
        X = ufl.SpatialCoordinate(msh) + self.u
        v, du = ufl.TestFunction(self.V), ufl.TrialFunction(self.V)
        u, u_old = self.u, self.u_old
        dvar = [ufl.variable(c) for c in self.c_par]
        tx, tx0 = dvar[2], self.c_par0[2]
        # -- femur: G1 vertical force, G2 moment about the AP load line, G3 ML force (free ML)
        F_c, B_d, B_x = 0, [], 0
        G = [0, 0, 0]
        D = [[0, 0, 0] for _ in range(3)]
        self._fz_forms = []
        for j, cond in enumerate(self.condyles):
            dsj = ds(int(cond.acts_on))
            g, n = cond.gap_ufl(X, self.c_psi, self.c_phi, self.c_ty, dvar[j], tx)
            xi = cond.to_femur_ufl(X, self.c_psi, self.c_phi, self.c_ty, dvar[j], tx)
            dc = X - cond.to_world_ufl(xi, self.c_psi0, self.c_phi0, self.c_ty0, self.c_par0[j], tx0)
            t = _penalty_traction(g, n, u, u_old, dc, self.k_n, mu_a, eps)
            F_c = F_c - ufl.inner(t, v) * dsj
            B_d.append(-ufl.inner(ufl.diff(t, dvar[j]), v) * dsj)
            B_x = B_x - ufl.inner(ufl.diff(t, tx), v) * dsj
            fz = -t[2]
            integrands = (fz, (X[0] - self.x_load) * fz, -t[0])
            for i, q in enumerate(integrands):
                G[i] = G[i] + q * dsj
                D[i][j] = ufl.diff(q, dvar[j]) * dsj
                D[i][2] = D[i][2] + ufl.diff(q, tx) * dsj
            self._fz_forms.append(fem.form(fz * dsj))
        B = [*B_d, B_x]
        # -- tray (fixed: rigid increment zero)
        zero = ufl.as_vector([0.0, 0.0, 0.0])
        tray_fz = 0
        self.tray_by_tag = {}
        for piece in self.tray_pieces:
            tag = int(piece.acts_on)
            if comm.allreduce(len(ft.find(tag)), MPI.SUM) == 0:
                continue
            g, n = _tray_gap_ufl(piece, X, self.c_ramp, self.interference)
            t = _penalty_traction(g, n, u, u_old, zero, self.k_n, mu_b, eps)
            F_c = F_c - ufl.inner(t, v) * ds(tag)
            tray_fz = tray_fz + t[2] * ds(tag)
            self.tray_by_tag[tag] = piece
        self._tray_fz = fem.form(tray_fz)
        dx = self.qm.dx
        R = ufl.inner(self.qm.sigma_q, strain_mandel(v)) * dx + F_c
        K = ufl.inner(ufl.dot(tangent_matrix(self.qm.C_q), strain_mandel(du)), strain_mandel(v)) * dx \
            + ufl.derivative(F_c, u, du)
        #: ML of the femur: "free" (ISO 14243-3; third unknown, G3 = 0) or "fixed" at t_x = 0
        self.ml_free = cfg.gait.femur_ml == "free"
        m = 3 if self.ml_free else 2
        Cv = [ufl.derivative(Gi, u, v) for Gi in G[:m]]
        self.solver = BorderedNewton(u, R, K, self.c_par[:m], B[:m], G[:m], Cv, [row[:m] for row in D[:m]], prefix,
                                     before_assembly=self.qm.update, weights=[1.0, 1.0 / 20.0, 1.0][:m],
                                     max_param_step=0.25, max_backtracks=4, free_steps=4)
        self._g3 = fem.form(G[2])
        # -- output samplers
        self.s_art = SurfaceSampler.create(self.V1, ft, [SurfaceTag.ARTICULAR_MEDIAL, SurfaceTag.ARTICULAR_LATERAL])
        self.s_back = SurfaceSampler.create(self.V1, ft, [SurfaceTag.BACKSIDE])
        self.s_per = SurfaceSampler.create(self.V1, ft, [SurfaceTag.RIM, *LOCK_TAGS, SurfaceTag.BACKSIDE])
        self.u1 = fem.Function(self.V1)
        self._setup_points()
        self.kin = None  # committed kinematics
        self.par = [0.0, 0.0, 0.0]  # committed (depth medial, depth lateral, femur ML translation), mm
        self.u_prev = fem.Function(self.V)  # the state before the last committed step (secant predictor)
        self.par_prev = None
        self._step_len = None
        self.hint = None  # (du, d_depth) of this frame in the previous cycle (cycle predictor)
        self.last_predictor = ""
        self._u_ref = None  # backside/periphery displacement at the start of the cycle
        self._k_ml = None  # dG3/dt_x (N/mm) of the last equilibrium (free ML)
        self.start_residuals = None  # (|R|, G - g) of the last predicted start, when evaluated
        self.hint_preferred = True  # the hint is this geometry's own previous cycle (prefer_cycle_predictor)

    # ------------------------------------------------------------------ measurement points
    def _setup_points(self):
        cfg = self.cfg
        self.pts = None
        if self.comm.rank != 0:
            return
        h = cfg.mesh.size_contact_mm
        P = self.s_back.points_mm
        s2 = cfg.femur.condyle_spacing_mm / 2
        ap = []
        for xc in (s2, -s2):  # medial, lateral
            near = np.flatnonzero(np.abs(P[:, 0] - xc) <= h)
            ap.append(int(near[np.argmin(P[near, 1] + 1e-3 * np.abs(P[near, 0] - xc))]))
        Q = self.s_per.points_mm
        band = np.flatnonzero(np.abs(Q[:, 1]) <= h)
        xmin = Q[band, 0].min()
        edge = band[Q[band, 0] <= xmin + 0.1]
        ml = int(edge[np.argmin(Q[edge, 2])])
        self.pts = {"ap_medial": ap[0], "ap_lateral": ap[1], "ml_lateral": ml,
                    "ap_medial_xyz": P[ap[0]].tolist(), "ap_lateral_xyz": P[ap[1]].tolist(),
                    "ml_lateral_xyz": Q[ml].tolist()}

    # ------------------------------------------------------------------ state
    def pose(self, kin: Kinematics, j: int, par=None):
        """(psi, phi, ty, depth_j, tx) of condyle j at ``kin`` with ``par`` (default: committed)."""
        p = self.par if par is None else par
        return (kin.psi, kin.phi, kin.ty, p[j], p[2])

    def set_target(self, kin: Kinematics):
        self._target = kin
        self.c_psi.value, self.c_phi.value, self.c_ty.value = kin.psi, kin.phi, kin.ty

    def recontact_step(self, j: int, min_pen: float = 2e-3) -> float:
        """Depth step (mm) that brings condyle j, out of contact, back onto the deformed surface.

        Step = g_min + min_pen: the closest node of the condyle's side then penetrates by
        ``min_pen`` at the current target pose (the Newton step of a condyle without force
        is undefined: its Schur pivot vanishes).
        """
        if j >= 2:
            return 0.0
        un = self._sample(self.s_art, self.u)
        step = None
        if self.comm.rank == 0:
            X = self.s_art.points_mm + un
            side = (X[:, 0] > 0) if j == 0 else (X[:, 0] <= 0)
            par = [float(c.value) for c in self.c_par]
            g = self.condyles[j].gap_np(X[side], *self.pose(self._target, j, par))[0].min()
            step = float(np.clip(g + min_pen, 0.0, 1.0))
        return self.comm.bcast(step, root=0)

    def commit(self, kin: Kinematics, step_len: float | None = None):
        """Accept the current state; ``step_len`` (frames) feeds the secant predictor."""
        if step_len is None:
            self._step_len = None
        else:
            self.u_prev.x.array[:] = self.u_old.x.array
            self.par_prev = list(self.par)
            self._step_len = float(step_len)
        self.u_old.x.array[:] = self.u.x.array
        self.qm.commit()
        self.kin = kin
        self.par = [float(c.value) for c in self.c_par]
        self.c_psi0.value, self.c_phi0.value, self.c_ty0.value = kin.psi, kin.phi, kin.ty
        for c0, d in zip(self.c_par0, self.par):
            c0.value = d

    def state_dict(self) -> dict:
        """The committed state (this rank's arrays): what a checkpoint must hold to continue."""
        return {"u": self.u_old.x.array.copy(), "u_prev": self.u_prev.x.array.copy(), "kin": self.kin,
                "par": list(self.par), "par_prev": self.par_prev, "step_len": self._step_len,
                "ramp": float(self.c_ramp.value), "material_state": self.qm.state.copy(),
                "n_dofs_local": int(self.u.x.array.size)}

    def load_state(self, d: dict) -> None:
        """Make ``d`` (from ``state_dict``) the committed state."""
        if d["n_dofs_local"] != self.u.x.array.size or d["material_state"].shape != self.qm.state.shape:
            raise ValueError("checkpoint: its mesh partition does not match this model")
        self.u.x.array[:] = d["u"]
        self.u_prev.x.array[:] = d["u_prev"]
        self.c_ramp.value = d["ramp"]
        for c, v in zip(self.c_par, d["par"]):
            c.value = v
        self.qm.state = d["material_state"].copy()
        self.qm.revert()
        self.commit(d["kin"])
        self.par_prev, self._step_len = d["par_prev"], d["step_len"]

    def revert(self):
        self.u.x.array[:] = self.u_old.x.array
        self.qm.revert()
        for c, d in zip(self.c_par, self.par):
            c.value = d

    def _sample(self, sampler, f):
        self.u1.interpolate(f)
        return sampler.sample(self.u1)

    def predict_depths(self, kin: Kinematics, min_pen: float = 2e-3):
        """Depths for the new pose keeping each condyle's deepest penetration (geometric predictor)."""
        un = self._sample(self.s_art, self.u)
        new = None
        if self.comm.rank == 0:
            X = self.s_art.points_mm + un
            new = []
            for j, cond in enumerate(self.condyles):
                side = (X[:, 0] > 0) if j == 0 else (X[:, 0] <= 0)
                g_old = cond.gap_np(X[side], *self.pose(self.kin, j))[0].min()
                g_new = cond.gap_np(X[side], *self.pose(kin, j))[0].min()
                pen = max(-g_old, min_pen)
                new.append(self.par[j] + g_new + pen)
        new = self.comm.bcast(new, root=0)
        for c, d in zip(self.c_depth, new):
            c.value = d

    def match_force_depths(self, kin: Kinematics, max_it: int = 25) -> bool:
        """Depths (and, with free ML, the ML position) that meet the border equations with u held.

        Newton on the border unknowns alone with D = dG/dp (surface functionals only, no
        cell work): G1 = F, G2 = 0 and, with free ML, G3 = 0. The penalty force at the held
        deformed surface then carries the new load over a realistic patch, so the first full
        Newton step is not a point-load step. Starts from the geometric predictor; a condyle
        without force is lowered to its first contact. Returns whether the equations were
        met to 1e-3 F (G2: 2e-2 F).
        """
        sol = self.solver
        m = sol.m
        tgt = np.asarray(self._targets(kin))
        F = max(kin.axial_force_n, 100.0)
        tol = np.array([1e-3, 2e-2, 1e-3])[:m] * F
        cap = np.array([0.05, 0.05, 0.1])[:m]
        for _ in range(max_it):
            g = np.array([sol.scalar(f) for f in sol.G]) - tgt
            if np.all(np.abs(g) <= tol):
                return True
            D = np.array([[sol.scalar(f) for f in row] for row in sol.D])
            live = np.abs(np.diag(D)) > 1e-9 * max(np.abs(D).max(initial=0.0), 1e-300)
            dp = np.zeros(m)
            if live.all():
                try:
                    dp = np.linalg.solve(D, -g)
                except np.linalg.LinAlgError:
                    return False
            else:
                for j in range(2):
                    dp[j] = -g[0] / D[0, j] / 2 if live[j] else 0.005
            dp = np.clip(dp, -cap, cap)
            for c, d in zip(self.c_par, dp):
                c.value = float(c.value) + float(d)
        return False

    def extrapolate(self, step_len: float) -> bool:
        """Secant predictor: u and depths continued along the last committed step.

        u* = u_n + r (u_n - u_(n-1)), d* = d_n + r (d_n - d_(n-1)), r = min(step_len / last, 1).
        Returns False (and changes nothing) when there is no last step to continue.
        """
        if self._step_len is None or self.par_prev is None:
            return False
        r = min(step_len / self._step_len, 1.0)
        self.u.x.array[:] = self.u_old.x.array + r * (self.u_old.x.array - self.u_prev.x.array)
        for c, d, d0 in zip(self.c_par, self.par, self.par_prev):
            c.value = d + r * (d - d0)
        return True

    def apply_hint(self, step_len: float) -> bool:
        """Cycle predictor: the same frame's increment of the previous cycle, ``self.hint``.

        u* = u_n + r du_prev, d* = d_n + r dd_prev with r the fraction of the frame.
        """
        if self.hint is None:
            return False
        du, dd = self.hint
        self.u.x.array[:] = self.u_old.x.array + step_len * du
        for c, d, inc in zip(self.c_par, self.par, dd):
            c.value = d + step_len * inc
        return True

    def _targets(self, kin):
        return [kin.axial_force_n, 0.0, 0.0][:self.solver.m]

    def predict(self, kin: Kinematics, step_len: float | None) -> str:
        """Start the Newton from the best of the predictors (smallest merit of the residuals).

        Candidates: ``geometric`` (each condyle keeps its deepest penetration, u unchanged),
        ``secant`` (the last step continued) and ``cycle`` (the previous cycle's increment
        of this frame). Returns the name of the one taken. With free ML and a ``cycle`` candidate
        from this geometry's previous cycle (``hint_preferred``; not a warm start's first cycle)
        that one is taken without evaluating the others when its residuals are finite: it is the
        only one that knows the frame's deformation increment (with ML held it cost more
        iterations: docs/knee_gait.md). ``self.start_residuals`` keeps the taken start's
        (|R|, G - g) when known.
        """
        self.start_residuals = None
        if (self.cfg.solver.prefer_cycle_predictor and self.ml_free and self.hint_preferred
                and step_len is not None and self.apply_hint(step_len)):
            rn, g = self.solver.residuals(self._targets(kin))
            if np.isfinite(self.solver.merit(rn, g)):
                self.start_residuals = (rn, g)
                return "cycle"
        cands = {}
        for name, setter in (("cycle", self.apply_hint), ("secant", self.extrapolate)):
            if step_len is not None and setter(step_len):
                cands[name] = (self.u.x.array.copy(), [float(c.value) for c in self.c_par])
        self.u.x.array[:] = self.u_old.x.array
        self.predict_depths(kin)
        cands["geometric"] = (self.u.x.array.copy(), [float(c.value) for c in self.c_par])
        if self.match_force_depths(kin):
            cands["force"] = (self.u.x.array.copy(), [float(c.value) for c in self.c_par])
        if len(cands) == 1:
            return "geometric"
        best, best_m = None, np.inf
        for name, (ua, dd) in cands.items():
            self.u.x.array[:] = ua
            for c, d in zip(self.c_par, dd):
                c.value = d
            rn, g = self.solver.residuals(self._targets(kin))
            m = self.solver.merit(rn, g)
            if np.isfinite(m) and m < best_m:
                best, best_m = name, m
        ua, dd = cands[best or "geometric"]
        self.u.x.array[:] = ua
        for c, d in zip(self.c_par, dd):
            c.value = d
        return best or "geometric"

    def solve(self, kin: Kinematics, ramp: float | None = None, step_len: float | None = None):
        self.set_target(kin)
        self.qm.dt_s = self.frame_dt_s * (1.0 if step_len is None else step_len)
        if ramp is not None:
            self.c_ramp.value = ramp
        self.last_predictor = self.predict(kin, step_len)
        s = self.cfg.solver
        F_scale = max(kin.axial_force_n, 100.0)
        tols = dict(tol_r=1e-6 * F_scale, tol_g=[1e-6 * F_scale, 2e-5 * F_scale, ML_TOL * F_scale][:self.solver.m],
                    max_it=s.max_newton_iterations, on_singular=self.recontact_step)
        if not self.ml_free:
            return self.solver.solve(self._targets(kin), **tols)
        return self._solve_free_ml(kin, tols, F_scale)

    def _solve_free_ml(self, kin: Kinematics, tols: dict, F: float):
        """Equilibrium with the femur's ML position t_x found by a bracketed Newton on G3(t_x) = 0.

        Each evaluation is the bordered Newton on (u, d_m, d_l) with t_x held; its last
        tangent gives dG3/dt_x along the equilibrium path (``reduced_sensitivity``) and the
        tangent predictor of the next evaluation (``add_sensitivity_step``). G3 does not increase
        with t_x (the dish and friction push a displaced femur back), so each evaluation's sign
        bounds the root on one side (``decreasing_root_step``).
        ``tols["max_it"]`` bounds the Newton iterations of all evaluations together. The search's
        evaluations are solved to ``ML_SEARCH_TOL`` x F until |G3| <= ML_NEAR x F;
        from there one Newton on all unknowns (t_x free) finishes to the full tolerances, or, if
        it fails within ``ML_FINISH_MAX_IT`` iterations, the search goes on with evaluations to
        the full tolerances. An evaluation that fails retreats halfway to the last equilibrium
        found. A start from the cycle predictor (a preconditioned cycle) whose ML force is already
        within ML_NEAR x F goes to the joint Newton directly. (Solving t_x in the same Newton as u
        oscillated at the 168-372 N swing frames: docs/knee_gait.md.)
        """
        sol, held, tgt = self.solver, [2], self._targets(kin)
        tol, budget = tols["tol_g"][2], tols["max_it"]
        loose = {**tols, "tol_r": ML_SEARCH_TOL * F, "tol_g": [ML_SEARCH_TOL * F] * 3}
        total = 0

        def newton(opts, cap=None, **kw):  # one bordered Newton within the (sub)step's iteration budget
            nonlocal total
            left = budget - total
            if left <= 0:
                return BorderedResult(False, 0, float("nan"), (float("nan"),) * 3, "iteration budget spent")
            r = sol.solve(tgt, **{**opts, "max_it": min(cap or left, left)}, **kw)
            total += r.iterations
            return r

        def restore(state):
            self.u.x.array[:] = state[0]
            for c, v in zip(self.c_par, state[1]):
                c.value = v

        def done(r):
            return BorderedResult(True, total, r.residual_norm, r.g_residuals, "converged")

        good = (self.u.x.array.copy(), [float(c.value) for c in self.c_par], float(self.par[2]))
        g0 = self.start_residuals[1] if self.start_residuals is not None else sol.residuals(tgt)[1]
        if self.last_predictor == "cycle" and abs(g0[2]) <= ML_NEAR * F:
            # a preconditioned cycle's start is close already: the joint Newton alone
            fin = newton(tols, ML_FINISH_MAX_IT)
            if fin.converged:
                return done(fin)
            restore(good)
        near, below, above, retreats = False, None, None, 0
        br = newton(loose, ML_SEARCH_MAX_IT, held=held, min_it=1 if self._k_ml is None else 0)
        for _ in range(ML_MAX_EVALUATIONS):
            x = float(self.c_par[2].value)
            if not br.converged:
                if near or retreats >= ML_MAX_RETREATS or total >= budget:
                    break
                # retreat: halfway back to the last equilibrium found (or the committed ML position)
                retreats += 1
                restore(good)
                self.c_par[2].value = 0.5 * (x + good[2])
                br = newton(loose, ML_SEARCH_MAX_IT, held=held)
                continue
            f = float(br.g_residuals[2])
            good = (self.u.x.array.copy(), [float(c.value) for c in self.c_par], x)
            sens = sol.reduced_sensitivity(held)
            if sens is not None:
                self._k_ml = float(sens[0][0, 0])
            if not near and abs(f) <= ML_NEAR * F:
                near = True
                # close to the root the ML response is smooth: one Newton on all unknowns finishes
                fin = newton(tols, ML_FINISH_MAX_IT)
                if fin.converged:
                    return done(fin)
                restore(good)
                br = newton(tols, held=held)  # else: the nested search, to the full tolerances
                continue
            if near and abs(f) <= tol:
                return done(br)
            if f > 0 and (below is None or x > below[0]):
                below = (x, f)
            if f < 0 and (above is None or x < above[0]):
                above = (x, f)
            x_new = decreasing_root_step(x, f, self._k_ml, below, above, ML_MAX_STEP_MM)
            if not (sens is not None and sol.add_sensitivity_step(held, [x_new - x])):
                self.c_par[2].value = x_new
            br = newton(tols, held=held) if near else newton(loose, ML_SEARCH_MAX_IT, held=held)
        else:
            return BorderedResult(False, total, br.residual_norm, br.g_residuals, "ML position not found")
        return BorderedResult(False, total, br.residual_norm, br.g_residuals, br.reason)

    def advance(self, target: Kinematics, ramp: float | None = None, before_commit=None):
        """Solve from the committed state to ``target`` with cut-backs; commit sub-steps.

        ``before_commit()`` runs on the converged final state before it is committed (forces
        and fields must be read there: committing zeroes the friction slip increment).
        Returns (ok, newton_iterations, substeps, cutbacks, last BorderedResult, before_commit's value).
        """
        extra = None
        start = self.kin
        done, frac, n_it, n_sub, cuts, consecutive = 0.0, 1.0, 0, 0, 0, 0
        res = None
        while done < 1.0 - 1e-12:
            goal = min(1.0, done + frac)
            sub = start.lerp(target, goal)
            res = self.solve(sub, ramp, step_len=goal - done)
            n_it += res.iterations
            if res.converged:
                if goal >= 1.0 - 1e-12 and before_commit is not None:
                    extra = before_commit()
                self.commit(sub, step_len=goal - done)
                done, n_sub, consecutive = goal, n_sub + 1, 0
                frac = min(1.0 - done, 2 * frac) if done < 1 else frac
                continue
            self.revert()
            cuts += 1
            consecutive += 1
            if consecutive > self.cfg.solver.max_cutbacks:
                return False, n_it, n_sub, cuts, res, None
            frac *= 0.5
        return True, n_it, n_sub, cuts, res, extra

    # ------------------------------------------------------------------ measurements
    def forces(self):
        """(medial, lateral vertical force on the femur, vertical force of the tray on the insert, ML force on
        the femur), N. Read before commit: committing zeroes the friction increment."""
        comm = self.comm
        fm, fl = (comm.allreduce(fem.assemble_scalar(f), MPI.SUM) for f in self._fz_forms)
        ft = comm.allreduce(fem.assemble_scalar(self._tray_fz), MPI.SUM)
        fx = comm.allreduce(fem.assemble_scalar(self._g3), MPI.SUM)
        return fm, fl, ft, fx

    def start_cycle_reference(self):
        self._u_ref = (self._sample(self.s_back, self.u), self._sample(self.s_per, self.u))

    def frame_fields(self, kin_start: Kinematics, par_start, u_art0, u_back0):
        """Nodal fields of the frame (rank 0, else None) and the micromotion measures."""
        ua, ub, up = (self._sample(s, self.u) for s in (self.s_art, self.s_back, self.s_per))
        if self.comm.rank != 0:
            return None
        out = {}
        # articular: each node against the nearer condyle
        X = self.s_art.points_mm + ua
        best = None
        for j, cond in enumerate(self.condyles):
            pose_new = self.pose(self.kin, j)
            pose_old = (kin_start.psi, kin_start.phi, kin_start.ty, par_start[j], par_start[2])
            dc = cond.rigid_increment_np(X, pose_old, pose_new)
            st = nodal_contact_state(X, ua - u_art0, lambda Y: cond.gap_np(Y, *pose_new), self.k_n,
                                     self.mu_a, self.eps, dc)
            if best is None:
                best = list(st)
            else:
                take = st[0] < best[0]
                for k in range(5):
                    best[k] = np.where(take[:, None] if best[k].ndim == 2 else take, st[k], best[k])
        out["articular"] = {"gap_mm": best[0], "pressure_mpa": best[1], "slip_mm": best[2],
                            "shear_traction_mpa": best[3], "displacement_mm": ua}
        Xb = self.s_back.points_mm + ub
        plane = self.tray_pieces[0]
        st = nodal_contact_state(Xb, ub - u_back0, plane.gap_np, self.k_n, self.mu_b, self.eps, np.zeros(3))
        out["backside"] = {"gap_mm": st[0], "pressure_mpa": st[1], "slip_mm": st[2],
                           "shear_traction_mpa": st[3], "displacement_mm": ub}
        rb, rp = self._u_ref
        d_b = ub - rb
        d_p = up - rp
        P = self.s_back.points_mm
        c = P.mean(axis=0)
        x, y = P[:, 0] - c[0], P[:, 1] - c[1]
        dm = d_b - d_b.mean(axis=0)
        ie = float(np.sum(x * dm[:, 1] - y * dm[:, 0]) / np.sum(x * x + y * y))
        mm = {"ap_medial_um": 1e3 * float(d_b[self.pts["ap_medial"], 1]),
              "ap_lateral_um": 1e3 * float(d_b[self.pts["ap_lateral"], 1]),
              "ml_um": 1e3 * float(d_p[self.pts["ml_lateral"], 0]),
              "ie_deg": math.degrees(ie)}
        na = self.s_back.nodal_area_mm2
        out["_stats"] = {"p_art": float(best[1].max(initial=0)), "p_back": float(st[1].max(initial=0)),
                         "area_back": float(na[st[1] > 0].sum()), **mm}
        return out


# ----------------------------------------------------------------------------------------
# checkpoint
# ----------------------------------------------------------------------------------------
class GaitCheckpoint:
    """Restart files of a gait run, one per MPI rank: ``<dir>/gait_rank<r>of<n>.pkl``.

    Written after every converged frame (temp file, then rename), so a stop or a crash
    loses at most the frame in progress. ``key`` identifies the run (mesh, physics, rank
    count); a file with another key is ignored. Pickle: read only checkpoints this tool
    wrote.
    """

    def __init__(self, directory, key: str):
        self.dir, self.key = Path(directory), str(key)

    def _path(self, comm) -> Path:
        return self.dir / f"gait_rank{comm.rank}of{comm.size}.pkl"

    def save(self, comm, payload: dict) -> None:
        import pickle

        self.dir.mkdir(parents=True, exist_ok=True)
        p = self._path(comm)
        tmp = p.with_suffix(".tmp")
        with open(tmp, "wb") as f:
            pickle.dump({"key": self.key, "payload": payload}, f, protocol=pickle.HIGHEST_PROTOCOL)
        tmp.replace(p)

    def load(self, comm) -> dict | None:
        """The saved payload when every rank has one with this key, else None."""
        import pickle

        p, d = self._path(comm), None
        if p.is_file():
            try:
                with open(p, "rb") as f:
                    d = pickle.load(f)
            except (OSError, EOFError, pickle.UnpicklingError):
                d = None
        ok = d is not None and d.get("key") == self.key
        if comm.allreduce(int(ok), MPI.MIN) == 0:
            return None
        return d["payload"]

    def clear(self, comm) -> None:
        self._path(comm).unlink(missing_ok=True)


# ----------------------------------------------------------------------------------------
# driver
# ----------------------------------------------------------------------------------------
def gait_frames(cfg: KneeRunConfig, n_frames: int) -> list[tuple[float, Kinematics]]:
    """(percent, Kinematics) of frames 1..n of a cycle (the last one is 100 % = 0 %)."""
    from tkrwear_cli.loading.gait import scaled

    g = cfg.gait
    w = scaled(iso14243_3(n_frames), {"axial_force_n": g.axial_force_scale, "ie_rotation_deg": g.ie_rotation_scale,
                                      "ap_displacement_mm": g.ap_displacement_scale})
    out = []
    for k in range(1, n_frames + 1):
        p = 100.0 * k / n_frames
        vals = w.at(p % 100.0)
        out.append((p, Kinematics(*(float(vals[c]) for c in CHANNELS))))
    return out


def _field_arrays(model: KneeGaitModel, per_frame: list, loads: list) -> dict:
    out = {}
    for surf, s in (("articular", model.s_art), ("backside", model.s_back)):
        d = {"node_ids": s.node_ids, "points_mm": s.points_mm, "triangles": s.triangles,
             "nodal_area_mm2": s.nodal_area_mm2, "step_load_n": np.array(loads)}
        for k in ("pressure_mpa", "gap_mm", "slip_mm", "shear_traction_mpa", "displacement_mm"):
            d[k] = np.array([f[surf][k] for f in per_frame])
        out[surf] = d
    return out


def run_knee_gait(cfg: KneeRunConfig, msh_path, n_frames: int | None = None, cycles: int | None = None,
                  progress=None, *, frames: list | None = None, seat_steps: int = 3, degree: int = 1,
                  model: KneeGaitModel | None = None, checkpoint: "GaitCheckpoint | None" = None,
                  warm_start: dict | None = None) -> KneeGaitResult:
    """Seat the insert, then run gait cycles until the cumulative micromotion settles.

    Parameters
    ----------
    cfg : knee run configuration (design + material, gait, contact, solver).
    msh_path : insert mesh from ``build_insert``.
    n_frames : frames per cycle (default ``cfg.gait.n_frames``).
    cycles : fixed number of cycles; default: repeat (up to
        ``cfg.gait.max_preconditioning_cycles``) until the peak cumulative backside
        micromotion changes by less than ``cfg.gait.micromotion_tolerance`` between cycles.
    progress : called with each ``FrameRecord``.
    frames : optional explicit list of ``(percent, Kinematics)`` replacing the ISO cycle
        (load-unload tests); the seating uses the first frame's kinematics at 0 % then.
    seat_steps : pre-steps ramping the interference and the first frame's load.
    checkpoint : a ``GaitCheckpoint``: the state after every converged frame is saved there,
        and a run that finds a matching checkpoint continues after its last frame
        (``result.resumed_from``); the seating is not repeated.
    warm_start : another run's ``result.final_state`` on a mesh of the same topology (the same
        insert after a geometry update): no seating; displacement, material history and
        depths are carried over, the first cycle's frames are predicted from the last cycle's
        increments, and preconditioning stops as soon as the peak cumulative micromotion is
        within the tolerance of the last cycle before the update.
    """
    n_frames = n_frames or cfg.gait.n_frames
    fr = frames if frames is not None else gait_frames(cfg, n_frames)
    if frames is None:  # seat at the 0 % frame of the cycle
        w0 = iso14243_3(n_frames).at(0.0)
        kin0 = Kinematics(*(float(w0[c]) for c in CHANNELS))
    else:  # seat at neutral kinematics with 10 % of the first frame's load
        kin0 = Kinematics(0.0, fr[0][1].axial_force_n * 0.1, 0.0, 0.0)
    model = model or KneeGaitModel(cfg, msh_path, degree=degree)
    model.frame_dt_s = cfg.gait.cycle_time_s / n_frames
    comm = model.comm
    res = KneeGaitResult(dofs=model.dofs, k_n=model.k_n)
    saved = checkpoint.load(comm) if checkpoint is not None else None
    if saved is None and warm_start is not None:
        saved = {"model": warm_start["model"], "records": [], "cycles": [], "seating": [], "cycle": 0,
                 "cycle_state": None, "prev_peak": warm_start["prev_peak"], "prev_states": warm_start["prev_states"]}
        res.warm_started = True
    if saved is not None:
        return _gait_cycles(model, cfg, fr, res, cycles, progress, checkpoint, saved)
    # -- seating: interference ramp and load ramp at the 0 % kinematics
    model.kin = Kinematics(kin0.flexion_deg, 0.0, kin0.ap_displacement_mm, kin0.ie_rotation_deg)
    model.commit(model.kin)
    for k in range(1, seat_steps + 1):
        t0 = time.perf_counter()
        s = k / seat_steps
        goal = Kinematics(kin0.flexion_deg, max(s, 0.05) * kin0.axial_force_n, kin0.ap_displacement_mm,
                          kin0.ie_rotation_deg)
        ok, nit, nsub, cuts, br, _ = model.advance(goal, ramp=s)
        res.seating.append({"step": k, "ramp": s, "load_n": goal.axial_force_n, "converged": ok,
                            "iterations": nit, "wall_s": time.perf_counter() - t0})
        if not ok:
            res.error = ConvergenceError(f"seating pre-step {k} (interference ramp {s:.2f}) did not converge: "
                                         f"{br.reason}")
            return res
    model.c_ramp.value = 1.0
    model._step_len = None  # the seating ramp is no trend for the gait frames
    return _gait_cycles(model, cfg, fr, res, cycles, progress, checkpoint, None)


def _gait_cycles(model, cfg, fr, res, cycles, progress, checkpoint, saved):
    """The gait cycles of ``run_knee_gait`` from the seated state or from a checkpoint."""
    comm = model.comm
    max_cycles = cycles or cfg.gait.max_preconditioning_cycles
    prev_peak, prev_states, start_cycle, cs = None, None, 0, None
    if saved is not None:
        model.load_state(saved["model"])
        res.records, res.cycles, res.seating = saved["records"], saved["cycles"], saved["seating"]
        prev_peak, prev_states, start_cycle, cs = (saved["prev_peak"], saved["prev_states"], saved["cycle"],
                                                   saved["cycle_state"])
        if not res.warm_started:
            res.resumed_from = {"cycle": start_cycle + 1, "frame": (cs or {}).get("next_frame", 0) + 1}
        if cs is not None:  # this process's solver timers start at zero
            cs["timing0"] = {k: 0.0 for k in model.solver.timing}

    def save(cyc, cycle_state):
        if checkpoint is not None:
            checkpoint.save(comm, {"model": model.state_dict(), "records": res.records, "cycles": res.cycles,
                                   "seating": res.seating, "prev_peak": prev_peak, "prev_states": prev_states,
                                   "cycle": cyc, "cycle_state": cycle_state})

    save(start_cycle, cs)
    for cyc in range(start_cycle, max_cycles):
        if cs is None:
            model.start_cycle_reference()
            cs = {"per_frame": [], "loads": [], "cum": None, "iterations": 0, "recs": [], "elapsed_s": 0.0,
                  "states": [(model.u_old.x.array.copy(), list(model.par))], "next_frame": 0,
                  "u_ref": model._u_ref, "timing0": dict(model.solver.timing)}
        model._u_ref = cs["u_ref"]
        per_frame, loads, recs, states = cs["per_frame"], cs["loads"], cs["recs"], cs["states"]
        tc = time.perf_counter() - cs["elapsed_s"]
        for i in range(cs["next_frame"], len(fr)):
            pct, kin = fr[i]
            t0 = time.perf_counter()
            if prev_states is not None:
                (u1, d1), (u0, d0) = prev_states[i + 1], prev_states[i]
                model.hint = (u1 - u0, [a - b for a, b in zip(d1, d0)])
                # a warm start's first cycle has the hints of another geometry: let the merit choose
                model.hint_preferred = not (res.warm_started and cyc == 0)
            kin_start, par_start = model.kin, list(model.par)
            ua0 = model._sample(model.s_art, model.u_old)
            ub0 = model._sample(model.s_back, model.u_old)
            def measure(kin_start=kin_start, par_start=par_start, ua0=ua0, ub0=ub0):
                # the converged final state, before commit; model.kin is still the start state
                kin_keep = model.kin
                model.kin = kin
                par_keep = model.par
                model.par = [float(c.value) for c in model.c_par]
                out = (model.forces(), model.frame_fields(kin_start, par_start, ua0, ub0))
                model.kin, model.par = kin_keep, par_keep
                return out

            ok, nit, nsub, cuts, br, meas = model.advance(kin, before_commit=measure)
            model.hint = None
            cs["iterations"] += nit
            if not ok:
                res.error = ConvergenceError(
                    f"cycle {cyc + 1} frame {i + 1} ({pct:.1f} % of cycle, F {kin.axial_force_n:.1f} N, flexion "
                    f"{kin.flexion_deg:.2f} deg) did not converge after {cfg.solver.max_cutbacks} cut-backs "
                    f"({br.reason}); frames before it are kept")
                return res
            (fm, fl, ftray, g3), ff = meas
            stats = comm.bcast(ff["_stats"] if ff else None, root=0)
            fz = fm + fl
            g1, g2 = br.g_residuals[:2]
            rec = FrameRecord(
                cycle=cyc + 1, frame=i + 1, percent=pct, flexion_deg=kin.flexion_deg,
                axial_force_n=kin.axial_force_n, ap_displacement_mm=kin.ap_displacement_mm,
                ie_rotation_deg=kin.ie_rotation_deg, depth_medial_mm=model.par[0],
                depth_lateral_mm=model.par[1], ml_translation_mm=model.par[2], ml_force_residual_n=float(g3),
                femur_force_n=fz, force_residual_n=float(g1),
                moment_residual_nmm=float(g2), residual_norm_n=float(br.residual_norm), tray_force_n=ftray,
                medial_force_n=fm, lateral_force_n=fl, medial_share=fm / fz if fz > 0 else float("nan"),
                max_pressure_articular_mpa=stats["p_art"], max_pressure_backside_mpa=stats["p_back"],
                backside_contact_area_mm2=stats["area_back"], ap_micromotion_medial_um=stats["ap_medial_um"],
                ap_micromotion_lateral_um=stats["ap_lateral_um"], ml_micromotion_um=stats["ml_um"],
                ie_micromotion_deg=stats["ie_deg"],
                max_plastic_strain=comm.allreduce(model.qm.max_equivalent_plastic_strain(), MPI.MAX),
                newton_iterations=nit, substeps=nsub, cutbacks=cuts, wall_s=time.perf_counter() - t0,
                predictor=model.last_predictor)
            recs.append(rec)
            res.records.append(rec)
            states.append((model.u_old.x.array.copy(), list(model.par)))
            if comm.rank == 0:
                ff.pop("_stats")
                per_frame.append(ff)
                loads.append(kin.axial_force_n)
                b = ff["backside"]
                inc = np.linalg.norm(b["slip_mm"], axis=1) * (b["pressure_mpa"] > 0)
                cs["cum"] = inc if cs["cum"] is None else cs["cum"] + inc
            cs["next_frame"], cs["elapsed_s"] = i + 1, time.perf_counter() - tc
            save(cyc, cs)
            if progress:
                progress(rec)
        cum, n_cyc_it = cs["cum"], cs["iterations"]
        peak, mean = (comm.bcast((float(cum.max()), float(cum.mean())) if comm.rank == 0 else None, root=0))
        change = None if prev_peak is None else abs(peak - prev_peak) / max(prev_peak, 1e-300)
        apm = np.array([r.ap_micromotion_medial_um for r in recs])
        apl = np.array([r.ap_micromotion_lateral_um for r in recs])
        ml = np.array([r.ml_micromotion_um for r in recs])
        ie = np.array([r.ie_micromotion_deg for r in recs])
        res.cycles.append(CycleSummary(
            cycle=cyc + 1, peak_cumulative_um=1e3 * peak, mean_cumulative_um=1e3 * mean, relative_change=change,
            ap_range_medial_um=float(np.ptp(np.append(apm, 0))), ap_range_lateral_um=float(np.ptp(np.append(apl, 0))),
            ap_max_medial_um=float(np.abs(apm).max()), ap_max_lateral_um=float(np.abs(apl).max()),
            ml_range_um=float(np.ptp(np.append(ml, 0))), ie_range_deg=float(np.ptp(np.append(ie, 0))),
            newton_iterations=n_cyc_it, wall_s=time.perf_counter() - tc,
            time_split_s={k: v - cs.get("timing0", {}).get(k, 0.0) for k, v in model.solver.timing.items()}))
        if comm.rank == 0:
            res.fields = _field_arrays(model, per_frame, loads)
            res.cumulative_micromotion_mm = cum
        prev_peak, prev_states, cs = peak, states, None
        if cycles is None and change is not None and change < cfg.gait.micromotion_tolerance:
            res.preconditioning_converged = True
            break
        save(cyc + 1, None)
    res.final_state = {"model": model.state_dict(), "prev_peak": prev_peak, "prev_states": prev_states}
    return res


def save_fields(result: KneeGaitResult, out_dir, cfg: KneeRunConfig) -> list[Path]:
    """Write ``fields_articular.npz`` and ``fields_backside.npz`` (docs/fields.md layout), rank 0."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for surf, d in result.fields.items():
        meta = {"surface": surf, "units": "mm, N, s, MPa", "material": cfg.material.name,
                "contact_model": "penalty-knee-bordered", "symmetry": "full", "source": "fe",
                "approximate_loading": True}
        p = out_dir / f"fields_{surf}.npz"
        extra = {"cumulative_micromotion_mm": result.cumulative_micromotion_mm} if surf == "backside" else {}
        np.savez(p, meta=np.array(json.dumps(meta)), **d, **extra)
        paths.append(p)
    return paths
