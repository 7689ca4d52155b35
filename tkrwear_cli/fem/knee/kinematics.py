"""Relative knee motion and rigid-body poses of the femur (the pose of the package docstring).

``Kinematics`` holds one (sub)step in ISO 14243-3 channels (and, under ISO 14243-1 force control,
the applied AP force and IE torque), ``PosedCondyle`` places a condyle at 0 deg / zero offset by
(psi, phi, ty, depth, tx) in UFL (forms) or NumPy (measurements), ``gait_frames`` gives the frames
of a cycle.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import ufl

from tkrwear_cli.config.knee import KneeRunConfig
from tkrwear_cli.geometry.rotations import rx, rz

CHANNELS = ("flexion_deg", "axial_force_n", "ap_displacement_mm", "ie_rotation_deg")
#: the channels of a force-controlled (ISO 14243-1) frame
FORCE_CHANNELS = ("flexion_deg", "axial_force_n", "ap_force_n", "ie_torque_nmm")


@dataclass(frozen=True)
class Kinematics:
    """Relative knee motion of one (sub)step in ISO 14243-3 channels (tray relative to femur).

    Under force control (ISO 14243-1) ``ap_force_n`` (N, on the tray along +y) and ``ie_torque_nmm``
    (N mm, on the tray about +z) are the applied loads, and ``ap_displacement_mm`` /
    ``ie_rotation_deg`` the solved (committed) or starting values of the AP / IE unknowns.
    """

    flexion_deg: float
    axial_force_n: float
    ap_displacement_mm: float
    ie_rotation_deg: float
    ap_force_n: float = 0.0
    ie_torque_nmm: float = 0.0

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
        return ufl.transpose(rx(phi)) * (ufl.transpose(rz(psi)) * X - A - t) + A

    def to_world_ufl(self, xi, psi, phi, ty, depth, tx=0.0):
        A = ufl.as_vector(self.A.tolist())
        t = ufl.as_vector([tx, ty, -depth])
        return rz(psi) * (rx(phi) * (xi - A) + A + t)

    def gap_ufl(self, X, psi, phi, ty, depth, tx=0.0):
        g, n0 = self.base.gap_ufl(self.to_femur_ufl(X, psi, phi, ty, depth, tx))
        return g, rz(psi) * (rx(phi) * n0)

    def to_femur_np(self, X, psi, phi, ty, depth, tx=0.0):
        t = np.array([tx, ty, -depth])
        return ((X @ rz(psi)) - self.A - t) @ rx(phi) + self.A

    def to_world_np(self, xi, psi, phi, ty, depth, tx=0.0):
        t = np.array([tx, ty, -depth])
        return ((xi - self.A) @ rx(phi).T + self.A + t) @ rz(psi).T

    def gap_np(self, X, psi, phi, ty, depth, tx=0.0):
        g, n0 = self.base.gap_np(self.to_femur_np(X, psi, phi, ty, depth, tx))
        return g, n0 @ (rz(psi) @ rx(phi)).T

    def rigid_increment_np(self, X, pose_old, pose_new):
        """X - (position at the old pose of the femur point now at X), (n, 3)."""
        xi = self.to_femur_np(X, *pose_new)
        return X - self.to_world_np(xi, *pose_old)


def kinematics_at(w, percent: float) -> Kinematics:
    """The ``Kinematics`` of waveform ``w`` at ``percent`` of the cycle.

    Displacement control: the four ISO 14243-3 channels. Force control: flexion, axial force and
    the applied AP force and IE torque; AP displacement and IE rotation are 0 (the solver's
    unknowns, started from the last committed state).
    """
    vals = w.at(percent % 100.0)
    if w.control == "force":
        fl, fa, fap, tie = (float(vals[c]) for c in FORCE_CHANNELS)
        return Kinematics(fl, fa, 0.0, 0.0, fap, tie)
    return Kinematics(*(float(vals[c]) for c in CHANNELS))


def gait_frames(cfg: KneeRunConfig, n_frames: int) -> list[tuple[float, Kinematics]]:
    """(percent, Kinematics) of frames 1..n of a cycle (the last one is 100 % = 0 %)."""
    from tkrwear_cli.loading.cycle import gait_cycle

    w = gait_cycle(cfg.gait, n_frames)  # gait.waveform or gait.csv_path, with the test-condition factors
    return [(100.0 * k / n_frames, kinematics_at(w, 100.0 * k / n_frames)) for k in range(1, n_frames + 1)]
