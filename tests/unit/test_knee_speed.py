"""Speed-ups of the deformable knee gait give the plain Newton + LU converged state (issue 13).

A coarse P1 insert (h = 2.5 mm) through a short J2 load-unload sequence with AP and IE motion;
each speed-up is run against the default (``solver.linear = "lu"``, full-rank MUMPS, ``solver.tangent_assembly =
"split"``) and the
records must agree to the Newton's tolerance (force residual 1e-6 F), the micromotion to 1e-6
relative (plus 1e-6 um). The runs use the regularised friction law: its stick stiffness mu p / eps (eps 0.1 um)
pins the converged state that tightly; under the return map at k_t = 0.05 k_n the
same force tolerance leaves 2.4e-5 relative on the AP micromotion between two linear solvers (measured).
"""

import math

import numpy as np
import pytest

import dolfinx_solver  # noqa: F401  (before dolfinx)
from tkrwear_cli.fem.knee import Kinematics, run_knee_gait

from conftest import amk_config, insert_mesh

FRAMES = [
    (1, Kinematics(0.0, 800.0, 0.0, 0.0)),
    (2, Kinematics(0.0, 2000.0, 0.0, 0.0)),
    (3, Kinematics(4.0, 2000.0, -1.0, -2.0)),
    (4, Kinematics(2.0, 900.0, -1.0, 0.0)),
]


def _cfg(**solver):
    return amk_config(mesh={"size_contact_mm": 2.5}, material={"name": "j2"}, solver=solver,
                      contact={"friction_law": "regularised"})


@pytest.fixture(scope="module")
def mesh(tmp_path_factory):
    return insert_mesh(tmp_path_factory, _cfg())


@pytest.fixture(scope="module")
def plain(mesh):
    from tkrwear_cli.io.progress import GaitProgress

    lines = []
    gp = GaitProgress(lines.append, len(FRAMES), cycles=1)
    res = run_knee_gait(_cfg(), mesh, frames=FRAMES, cycles=1, progress=gp)
    res.lines, res.progress = lines, gp
    return res


def _same_state(a, b, rtol=1e-6, n_frames=len(FRAMES)):
    assert a.error is None and b.error is None, (a.error, b.error)
    assert len(a.records) == len(b.records) == n_frames
    for ra, rb in zip(a.records, b.records):
        F = ra.axial_force_n
        assert abs(ra.force_residual_n) <= 1e-6 * F and abs(rb.force_residual_n) <= 1e-6 * F
        for k in ("ap_micromotion_medial_um", "ap_micromotion_lateral_um", "ml_micromotion_um"):
            va, vb = getattr(ra, k), getattr(rb, k)
            assert abs(va - vb) <= rtol * abs(va) + 1e-6, (k, ra.frame, va, vb)
        for k in ("depth_medial_mm", "depth_lateral_mm", "medial_force_n", "max_pressure_backside_mpa"):
            va, vb = getattr(ra, k), getattr(rb, k)
            assert abs(va - vb) <= rtol * abs(va) + 1e-6, (k, ra.frame, va, vb)
    ca, cb = np.asarray(a.cumulative_micromotion_mm), np.asarray(b.cumulative_micromotion_mm)
    assert np.allclose(ca, cb, rtol=rtol, atol=1e-9 + rtol * ca.max())


def test_frozen_lu_gmres_gives_the_lu_state_with_fewer_factorisations(mesh, plain):
    fast = run_knee_gait(_cfg(linear="frozen_lu_gmres"), mesh, frames=FRAMES, cycles=1)
    _same_state(plain, fast)
    cp, cf = plain.cycles[0].solver_counts, fast.cycles[0].solver_counts
    assert cp["factorisations"] == cp["tangents"]  # lu: one factorisation per Newton iteration
    assert cf["factorisations"] < cf["tangents"] and cf["krylov_iterations"] > 0



def test_split_tangent_gives_the_full_assembly_state_on_the_same_newton_path(mesh, plain):
    """``solver.tangent_assembly``: the default ``split`` (reference cell stiffness once, the plastic cells and the
    contact terms per iteration) against the whole form every iteration: the same matrix up to round-off, so the
    same Newton iterations per frame and the same converged state to 1e-9 relative."""
    full = run_knee_gait(_cfg(tangent_assembly="full"), mesh, frames=FRAMES, cycles=1)
    assert [r.newton_iterations for r in full.records] == [r.newton_iterations for r in plain.records]
    _same_state(full, plain, rtol=1e-9)
    assert max(r.max_plastic_strain for r in plain.records) > 0  # the plastic cells were assembled on their own


def test_mumps_blr_gives_the_lu_state(mesh, plain):
    """``solver.mumps_blr_tolerance``: the approximate factors change no converged figure beyond 1e-6."""
    _same_state(plain, run_knee_gait(_cfg(mumps_blr_tolerance=1e-8), mesh, frames=FRAMES, cycles=1))


def test_the_field_bound_of_1e_4_F_gives_the_1e_6_F_state_in_fewer_iterations(mesh, monkeypatch):
    """``FIELD_RTOL``: |R| <= 1e-4 max(F, 100 N) (the default since 2026-12-24) against the former 1e-6, on 12 frames
    of the ISO 14243-3 cycle from the seated insert: the last quadratic iterations it drops change the micromotion,
    depths, forces and pressures by less than 1e-4 relative, no frame takes more iterations and some take fewer.
    The force balance (``EQUATION_RTOLS``, 1e-6 F) holds in both."""
    import tkrwear_cli.fem.knee.model as model
    from tkrwear_cli.fem.knee.driver import gait_frames

    assert model.FIELD_RTOL == 1e-4
    frames = gait_frames(_cfg(), 12)
    loose = run_knee_gait(_cfg(), mesh, frames=frames, cycles=1)
    monkeypatch.setattr(model, "FIELD_RTOL", 1e-6)
    tight = run_knee_gait(_cfg(), mesh, frames=frames, cycles=1)
    _same_state(tight, loose, rtol=1e-4, n_frames=12)
    its = [(r.newton_iterations, t.newton_iterations) for r, t in zip(loose.records, tight.records)]
    assert all(a <= b for a, b in its) and sum(a for a, _ in its) < sum(b for _, b in its), its
    assert all(r.residual_norm_n <= 1e-4 * max(r.axial_force_n, 100.0) for r in loose.records)
    assert all(t.residual_norm_n <= 1e-6 * max(t.axial_force_n, 100.0) for t in tight.records)


def test_gait_progress_counts_runs_cycles_and_a_shrinking_time_left():
    """Two runs of two 4-frame cycles at 1 s per frame: the stage's time left counts down to 0."""
    from types import SimpleNamespace

    from tkrwear_cli.io.progress import GaitProgress, format_duration

    lines, now = [], [0.0]
    gp = GaitProgress(lines.append, 4, label="predict", runs=2, unit="update", cycles=2, clock=lambda: now[0])
    for _ in range(2):
        gp.start_run()
        for cyc in (1, 2):
            for f in range(1, 5):
                now[0] += 1.0
                gp(SimpleNamespace(cycle=cyc, frame=f, percent=25.0 * f, axial_force_n=1000.0, newton_iterations=3,
                                   wall_s=1.0, ap_micromotion_medial_um=1.0, ap_micromotion_lateral_um=1.0))
        gp.end_run(2)
    stage = [h[2] for h in gp.history]
    assert stage == [float(15 - k) for k in range(16)]
    assert [h[1] for h in gp.history[:4]] == [3.0, 2.0, 1.0, 0.0]
    assert "predict update 1/2 cycle 1 frame   1/4" in lines[0] and "~15 s (predict)" in lines[0]
    assert "update 2/2" in lines[-1] and format_duration(3725) == "1 h 02 min"



def test_the_gait_prints_every_frame_with_a_finite_shrinking_eta(plain):
    """The stages' progress callback on the real gait (the plain run's lines)."""
    import re

    pat = re.compile(r"simulate cycle 1 frame +(\d)/4 .* Newton +(\d+) .* elapsed (.+?), left ~(.+?) \(cycle\), "
                     r"~(.+?) \(simulate\)")
    hits = [m.groups() for m in map(pat.search, plain.lines) if m]
    assert [int(h[0]) for h in hits] == [1, 2, 3, 4], plain.lines
    assert [int(h[1]) for h in hits] == [r.newton_iterations for r in plain.records]
    left = [h[2] for h in plain.progress.history]
    assert all(math.isfinite(x) and x >= 0 for x in left) and left[-1] == 0.0 and left[0] > 0
    assert left[2] < left[0], left
