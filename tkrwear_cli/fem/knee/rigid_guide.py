"""The rigid-body fast path's AP / IE equilibrium of a force-controlled (sub)step: start and branch reference.

Under ISO 14243-1 force control the deformable gait's outer AP / IE search (``force_search``) starts from,
and stays within a bound of, the fast path's solution of the same (sub)step
(:class:`~tkrwear_cli.contact.knee_force.ForceControl` on the insert's articular surface, seconds per
frame): its friction history is the deformable model's committed pose, its loads the (sub)step's.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from tkrwear_cli.contact.knee_force import ForceControl
from tkrwear_cli.contact.knee_rigid import KneeRigidModel
from tkrwear_cli.contact.rigid_body import make_pressure_model
from tkrwear_cli.contact.rigid_pose import FemurPose, read_articular_surface
from tkrwear_cli.errors import ConvergenceError
from tkrwear_cli.fem.knee.kinematics import Kinematics

#: the pressure-overclosure law of the guide for every deformable insert material (**assumption**: the J2
#: UHMWPE law of the fast path; only a start and a bound, the deformable equilibrium is solved exactly)
GUIDE_LAW = "rigid_linear_ef"
#: largest departure of the deformable AP (mm) / IE (deg) solution from the guide's (**assumption**: 4x / 3x the
#: largest measured on the J2 12-frame ISO 14243-1 cycle, 0.37 mm / 1.0 deg, docs/knee_gait.md); the outer search
#: keeps its trials within it, so a (sub)step whose root lies beyond it is cut back instead of landing on a far
#: branch of the equilibrium (measured: AP -8.74 mm / IE +20.1 deg against the fast path's -1.74 / +4.1 at 8 frames)
GUIDE_BOUND = np.array([1.5, 3.0])


class RigidGuide:
    """The fast path's force-controlled (AP mm, IE deg) of one (sub)step from a committed pose.

    Parameters
    ----------
    cfg : the knee run config (design, gait restraint, contact friction)
    msh_path : the insert mesh (its articular surface is the rigid-body surface)
    """

    def __init__(self, cfg, msh_path):
        surf = read_articular_surface(msh_path)
        x_load = cfg.gait.axial_offset_medial_fraction * cfg.tray.tray_ml_width_mm
        self.model = KneeRigidModel(cfg, surf, make_pressure_model(GUIDE_LAW), x_load)
        self.mu, self.eps = float(cfg.contact.friction_coefficient), float(cfg.contact.slip_regularisation_mm)
        self._cache: dict = {}
        self.solves = 0  #: rigid frame solves so far
        self.failures = 0  #: (sub)steps without a guide (the fast path's solve failed)

    def solve(self, start: Kinematics, goal: Kinematics, restraint) -> tuple[float, float] | None:
        """(AP mm, IE deg) of the fast path at ``goal``'s flexion and loads after the pose of ``start``
        (its flexion, solved AP and IE and axial load: the friction history) with ``restraint``, or None when the
        fast path does not converge (:meth:`ForceControl.solve_frame
        <tkrwear_cli.contact.knee_force.ForceControl.solve_frame>` on a one-frame waveform)."""
        key = (*(round(float(v), 12) for v in (*vars(start).values(), *vars(goal).values())), restraint)
        if key in self._cache:
            return self._cache[key]
        ch = {"flexion_deg": np.array([goal.flexion_deg]), "axial_force_n": np.array([goal.axial_force_n]),
              "ap_force_n": np.array([goal.ap_force_n]), "ie_torque_nmm": np.array([goal.ie_torque_nmm])}
        fc = ForceControl(self.model, SimpleNamespace(channels=ch), restraint, self.mu, self.eps)
        # the previous pose: the start's AP / IE / flexion with the rigid femur's own (dz, vv) equilibrium at the start's
        # axial load (from 0): the guide is a function of (start, goal, restraint) alone, so a resumed run and every
        # MPI rank get the same one
        self.solves += 1
        try:
            prev, _ = self.model.solve_frame(FemurPose(start.flexion_deg, start.ap_displacement_mm,
                                                       start.ie_rotation_deg), start.axial_force_n)
            guess = FemurPose(goal.flexion_deg, start.ap_displacement_mm, start.ie_rotation_deg, prev.dz_mm, prev.vv_rad)
            pose, _, _ = fc.solve_frame(0, prev, guess)
        except ConvergenceError:
            self.failures += 1
            out = None
        else:
            out = (float(pose.ap_mm), float(pose.ie_deg))
        self._cache[key] = out
        return out

    @staticmethod
    def femur_unknowns(ap_ie) -> np.ndarray:
        """(t_y mm, psi rad) of the femur for a tray (AP mm, IE deg): t_y = -AP, psi = -IE."""
        return np.array([-ap_ie[0], -math.radians(ap_ie[1])])
