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
converged (sub)step. Unknowns (u, d_medial, d_lateral, t_x) by the bordered Newton of
:mod:`tkrwear_cli.fem.bordered`. Under ISO 14243-1 force control (``gait.waveform = "iso14243_1"``) the
femur's AP translation and IE rotation are unknowns too, balanced on the tray by the applied AP force
and IE torque, the soft-tissue restraint and the articular contact, friction included
(``forms.build_forms``, ``force_search``; docs/knee_gait.md).

Modules, each importing only modules named before it: ``records`` (frame and cycle figures,
field files) and ``checkpoint`` (restart files), ``kinematics`` (relative motion, posed
condyles, the ISO frames), ``forms`` (penalty tractions and the UFL forms), the mixins of the
model ``predictors``, ``ml_search`` (the femur's free ML position), ``force_search`` (AP / IE under
force control) and ``measures``, then
``model`` (``KneeGaitModel``) and ``driver`` (seating and the gait cycles, ``run_knee_gait``).
"""

from tkrwear_cli.fem.knee.checkpoint import GaitCheckpoint
from tkrwear_cli.fem.knee.driver import CycleState, run_knee_gait
from tkrwear_cli.fem.knee.forms import G_ACT
from tkrwear_cli.fem.knee.kinematics import CHANNELS, Kinematics, PosedCondyle, gait_frames
from tkrwear_cli.fem.knee.model import KneeGaitModel
from tkrwear_cli.fem.knee.records import CycleSummary, FrameRecord, KneeGaitResult, save_fields

__all__ = ["CHANNELS", "G_ACT", "CycleState", "CycleSummary", "FrameRecord", "GaitCheckpoint", "Kinematics",
           "KneeGaitModel", "KneeGaitResult", "PosedCondyle", "gait_frames", "run_knee_gait", "save_fields"]
