"""UFL forms of the insert between the posed femur condyles and the fixed tray.

Penalty contact with vertex quadrature on the contact facets, active below a gap of ``G_ACT``,
Coulomb friction on the slip increment since the last converged (sub)step by the law
``contact.friction_law`` (regularised, or the return map whose committed traction is the
model's ``friction_states``, one per contact tag; :mod:`tkrwear_cli.contact.friction`). ``build_forms`` gives the weak residual, its Jacobian and
the border terms of the bordered Newton on (u, d_medial, d_lateral, t_x).
"""

from __future__ import annotations

from dataclasses import dataclass

import ufl
from dolfinx import fem
from mpi4py import MPI

from tkrwear_cli.contact.friction import make_contact_law
from tkrwear_cli.contact.penalty import tangential_slip
from tkrwear_cli.contact.surfaces import Plane
from tkrwear_cli.fem.mandel import strain_mandel, tangent_matrix
from tkrwear_cli.contact.rigid_parts import Intersection, RoundedRectWall

G_ACT = 1e-6  #: mm, gap below which the penalty is active (seated faces at g = 0 are active)


def contact_law(k_n, mu, eps, law: str = "regularised", k_t=None):
    """The knee's contact law ``law`` (penalty + Coulomb friction), active for g < G_ACT (the forms and
    the written fields both use it, :mod:`tkrwear_cli.contact.friction`)."""
    return make_contact_law(law, k_n=k_n, mu=mu, eps_slip_mm=eps, k_t=k_t, g_act_mm=G_ACT)


def _penalty_traction(g, n, u, u_old, dc, k_n, mu, eps, law="regularised", k_t=None, state=None):
    """Traction of :func:`contact_law` at gap g, normal n (UFL); ``state`` the contact tag's
    ``FrictionState`` of a stateful law, bound here to the t_T it commits."""
    cl = contact_law(k_n, mu, eps, law, k_t)
    t = cl.traction_ufl(g, n, tangential_slip(u, u_old, n, dc) if mu > 0 else None,
                        None if state is None else state.t_old)
    if state is not None:
        state.bind(t - cl.pressure_ufl(g) * n)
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


@dataclass
class KneeForms:
    """The forms of ``build_forms``: UFL for the bordered Newton, compiled force functionals.

    The border unknowns are p = (d_medial, d_lateral, t_x) (mm), the femur equations G1
    (vertical force, N), G2 (moment about the AP load line, N mm) and G3 (ML force, N).
    """

    R: object  #: weak residual of the insert (N), UFL
    K: object  #: its Jacobian dR/du, UFL
    B: list  #: dR/dp_j per border unknown, UFL vector forms
    G: list  #: femur functionals G_i, UFL scalar forms
    C: list  #: dG_i/du, UFL vector forms
    D: list  #: D[i][j] = dG_i/dp_j, UFL scalar forms
    fz_forms: list  #: compiled vertical contact force on the femur of each condyle (medial, lateral), N
    tray_fz: object  #: compiled vertical force of the tray (backside + locks) on the insert, N
    tray_by_tag: dict  #: the tray pieces that have facets on the mesh, by facet tag


def build_forms(model, ft) -> KneeForms:
    """Contact, residual and border forms of ``model``, a ``KneeGaitModel`` under construction.

    Reads the model's mesh ``msh``, ``comm``, unknowns ``u`` and ``u_old``, space ``V``, material
    ``qm``, ``condyles`` and ``tray_pieces``, the pose constants (``c_psi, c_phi, c_ty`` now and
    ``c_psi0, c_phi0, c_ty0`` at the last converged state), the border unknowns ``c_par`` and
    ``c_par0``, the interference ramp ``c_ramp``, ``interference``, ``k_n``, ``mu_a``, ``mu_b``,
    ``eps``, the friction law (``friction_law``, ``k_t``, ``friction_states`` by facet tag) and
    ``x_load``; ``ft`` are the facet tags. Binds the friction states' commit expressions.
    """
    msh, comm = model.msh, model.comm
    mu_a, mu_b, eps = model.mu_a, model.mu_b, model.eps
    md_v = {"quadrature_degree": 1, "quadrature_rule": "vertex"}
    ds = ufl.Measure("ds", domain=msh, subdomain_data=ft, metadata=md_v)
    X = ufl.SpatialCoordinate(msh) + model.u
    v, du = ufl.TestFunction(model.V), ufl.TrialFunction(model.V)
    u, u_old = model.u, model.u_old
    dvar = [ufl.variable(c) for c in model.c_par]
    tx, tx0 = dvar[2], model.c_par0[2]
    # -- femur: G1 vertical force, G2 moment about the AP load line, G3 ML force (free ML)
    F_c, B_d, B_x = 0, [], 0
    G = [0, 0, 0]
    D = [[0, 0, 0] for _ in range(3)]
    fz_forms = []
    for j, cond in enumerate(model.condyles):
        dsj = ds(int(cond.acts_on))
        g, n = cond.gap_ufl(X, model.c_psi, model.c_phi, model.c_ty, dvar[j], tx)
        xi = cond.to_femur_ufl(X, model.c_psi, model.c_phi, model.c_ty, dvar[j], tx)
        dc = X - cond.to_world_ufl(xi, model.c_psi0, model.c_phi0, model.c_ty0, model.c_par0[j], tx0)
        t = _penalty_traction(g, n, u, u_old, dc, model.k_n, mu_a, eps, model.friction_law, model.k_t,
                              model.friction_states.get(int(cond.acts_on)))
        F_c = F_c - ufl.inner(t, v) * dsj
        B_d.append(-ufl.inner(ufl.diff(t, dvar[j]), v) * dsj)
        B_x = B_x - ufl.inner(ufl.diff(t, tx), v) * dsj
        fz = -t[2]
        integrands = (fz, (X[0] - model.x_load) * fz, -t[0])
        for i, q in enumerate(integrands):
            G[i] = G[i] + q * dsj
            D[i][j] = ufl.diff(q, dvar[j]) * dsj
            D[i][2] = D[i][2] + ufl.diff(q, tx) * dsj
        fz_forms.append(fem.form(fz * dsj))
    B = [*B_d, B_x]
    # -- tray (fixed: rigid increment zero)
    zero = ufl.as_vector([0.0, 0.0, 0.0])
    tray_fz = 0
    tray_by_tag = {}
    for piece in model.tray_pieces:
        tag = int(piece.acts_on)
        if comm.allreduce(len(ft.find(tag)), MPI.SUM) == 0:
            continue
        g, n = _tray_gap_ufl(piece, X, model.c_ramp, model.interference)
        t = _penalty_traction(g, n, u, u_old, zero, model.k_n, mu_b, eps, model.friction_law, model.k_t,
                              model.friction_states.get(tag))
        F_c = F_c - ufl.inner(t, v) * ds(tag)
        tray_fz = tray_fz + t[2] * ds(tag)
        tray_by_tag[tag] = piece
    tray_fz_form = fem.form(tray_fz)
    dx = model.qm.dx
    R = ufl.inner(model.qm.sigma_q, strain_mandel(v)) * dx + F_c
    K = ufl.inner(ufl.dot(tangent_matrix(model.qm.C_q), strain_mandel(du)), strain_mandel(v)) * dx \
        + ufl.derivative(F_c, u, du)
    C = [ufl.derivative(Gi, u, v) for Gi in G]
    return KneeForms(R=R, K=K, B=B, G=G, C=C, D=D, fz_forms=fz_forms, tray_fz=tray_fz_form, tray_by_tag=tray_by_tag)
