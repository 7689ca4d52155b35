"""Measurements of the knee gait model: micromotion points, contact forces and the nodal fields of a frame."""

from __future__ import annotations

import math

import numpy as np
from dolfinx import fem
from mpi4py import MPI

from tkrwear_cli.fem.knee.forms import contact_law
from tkrwear_cli.fem.knee.kinematics import Kinematics


class Measures:
    """The measurements of ``KneeGaitModel`` (a mixin): they read the state and set only their references.

    Uses the model's samplers (``s_art``, ``s_back``, ``s_per``), ``condyles``, ``tray_pieces``,
    the compiled force forms (``_fz_forms``, ``_tray_fz``, ``_g3``) and the contact parameters;
    the references are the measurement points ``pts`` and the cycle's start displacement ``_u_ref``.
    """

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

    def _law(self, mu, law):
        """The contact law ``law`` of the forms with friction coefficient ``mu``."""
        return contact_law(self.k_n, mu, self.eps, law, self.k_t)

    def frame_fields(self, kin_start: Kinematics, par_start, u_art0, u_back0):
        """Nodal fields of the frame (rank 0, else None) and the micromotion measures.

        Slips are over the frame. The shear traction is the law's on the same increment
        (regularised), or, for the stateful return map, on the increment since the last commit
        with the committed traction of each contact tag (what the forms solved).
        """
        ua, ub, up = (self._sample(s, self.u) for s in (self.s_art, self.s_back, self.s_per))
        stateful = bool(self.friction_states)
        if stateful:  # collective samples first
            ua_c, ub_c = self._sample(self.s_art, self.u_old), self._sample(self.s_back, self.u_old)
            t_art = [self._sample(self.s_art, self.friction_states[int(c.acts_on)].t_old)
                     if int(c.acts_on) in self.friction_states else None for c in self.condyles]
            tag_b = int(self.tray_pieces[0].acts_on)
            t_back = self._sample(self.s_back, self.friction_states[tag_b].t_old) \
                if tag_b in self.friction_states else None
        if self.comm.rank != 0:
            return None
        out = {}
        # articular: each node against the nearer condyle
        X = self.s_art.points_mm + ua
        best = None
        law_a = self._law(self.mu_a, self.articular_law)
        for j, cond in enumerate(self.condyles):
            pose_new = self.pose(self.kin, j)
            pose_old = self.pose(kin_start, j, par_start)
            dc = cond.rigid_increment_np(X, pose_old, pose_new)
            gap = lambda Y, pose_new=pose_new, cond=cond: cond.gap_np(Y, *pose_new)  # noqa: E731
            st = list(law_a.nodal_state(X, ua - u_art0, gap, dc))
            if stateful and t_art[j] is not None:
                pose_c = (float(self.c_psi0.value), float(self.c_phi0.value), float(self.c_ty0.value),
                          float(self.c_par0[j].value), float(self.c_par0[2].value))
                dc_c = cond.rigid_increment_np(X, pose_c, pose_new)
                st[3] = law_a.nodal_state(X, ua - ua_c, gap, dc_c, t_art[j])[3]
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
        law_b = self._law(self.mu_b, self.friction_law)
        st = list(law_b.nodal_state(Xb, ub - u_back0, plane.gap_np, np.zeros(3)))
        if stateful and t_back is not None:
            st[3] = law_b.nodal_state(Xb, ub - ub_c, plane.gap_np, np.zeros(3), t_back)[3]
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
