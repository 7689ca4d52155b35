"""Relative knee motion and rigid-body poses of the femur (the pose of the package docstring).

``Kinematics`` holds one (sub)step in ISO 14243-3 channels, ``PosedCondyle`` places a condyle
at 0 deg / zero offset by (psi, phi, ty, depth, tx) in UFL (forms) or NumPy (measurements),
``gait_frames`` gives the frames of a cycle.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import ufl

from tkrwear_cli.config.knee import KneeRunConfig

CHANNELS = ("flexion_deg", "axial_force_n", "ap_displacement_mm", "ie_rotation_deg")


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


def gait_frames(cfg: KneeRunConfig, n_frames: int) -> list[tuple[float, Kinematics]]:
    """(percent, Kinematics) of frames 1..n of a cycle (the last one is 100 % = 0 %)."""
    from tkrwear_cli.loading.cycle import gait_cycle, require_displacement_control

    require_displacement_control(cfg.gait, "the deformable knee gait")
    w = gait_cycle(cfg.gait, n_frames)  # gait.waveform or gait.csv_path, with the test-condition factors
    out = []
    for k in range(1, n_frames + 1):
        p = 100.0 * k / n_frames
        vals = w.at(p % 100.0)
        out.append((p, Kinematics(*(float(vals[c]) for c in CHANNELS))))
    return out
