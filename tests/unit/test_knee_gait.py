"""Deformable knee gait solver (tkrwear_cli/fem/knee/) on a coarse P1 insert mesh.

A short load-unload sequence with AP and IE motion (not the full ISO cycle, which takes a
few minutes; see docs/knee_gait.md for its measured numbers). One module-scoped run per
tray finish, shared by the tests.
"""

import math

import numpy as np
import pytest

import dolfinx_solver  # noqa: F401  (before dolfinx)
from tkrwear_cli.config.knee import KneeRunConfig
from tkrwear_cli.fem.knee import Kinematics, PosedCondyle, run_knee_gait
from tkrwear_cli.contact.rigid_parts import femoral_component

from conftest import amk_config, insert_mesh

#: load-unload: ramp at 0 deg, then AP + IE at peak load, then unload back to neutral
FRAMES = [
    (1, Kinematics(0.0, 800.0, 0.0, 0.0)),
    (2, Kinematics(0.0, 2000.0, 0.0, 0.0)),
    (3, Kinematics(4.0, 2000.0, -1.0, -2.0)),
    (4, Kinematics(4.0, 2000.0, -2.0, 1.0)),
    (5, Kinematics(2.0, 900.0, -1.0, 0.0)),
    (6, Kinematics(0.0, 200.0, 0.0, 0.0)),
]


def _cfg(finish="cocr_polished", material="linear_elastic") -> KneeRunConfig:
    return amk_config(mesh={"size_contact_mm": 2.5}, material={"name": material}, contact={"tray_finish": finish})


@pytest.fixture(scope="module")
def mesh(tmp_path_factory):
    return insert_mesh(tmp_path_factory, _cfg())


@pytest.fixture(scope="module")
def run_cocr(mesh):
    return run_knee_gait(_cfg("cocr_polished"), mesh, frames=FRAMES, cycles=1)


@pytest.fixture(scope="module")
def run_ti(mesh):
    return run_knee_gait(_cfg("ti_grit_blasted"), mesh, frames=FRAMES, cycles=1)


def test_posed_condyle_matches_rigid_parts():
    """The Constant-driven pose reproduces femoral_component's own flexion + offset placement."""
    cfg = _cfg()
    base = femoral_component(cfg, 0.0, (0.0, 0.0, 0.0))[0]
    placed = femoral_component(cfg, 12.0, (0.0, 0.7, -0.3))[0]
    X = np.random.default_rng(1).uniform([10, -15, 4], [30, 15, 12], size=(200, 3))
    g_ref, n_ref = placed.gap_np(X)
    g, n = PosedCondyle(base).gap_np(X, 0.0, math.radians(12.0), 0.7, 0.3)
    assert np.allclose(g, g_ref, atol=1e-12) and np.allclose(n, n_ref, atol=1e-12)


def test_equilibrium_every_frame(run_cocr):
    res = run_cocr
    assert res.error is None, res.error
    assert len(res.records) == len(FRAMES)
    for r, (_, kin) in zip(res.records, FRAMES):
        F = kin.axial_force_n
        assert abs(r.force_residual_n) <= 1e-5 * F, r
        assert abs(r.moment_residual_nmm) <= 1e-4 * F, r
        assert abs(r.femur_force_n - F) <= 1e-5 * F
        # the tray carries the same load (independent check through the insert's equilibrium)
        assert abs(r.tray_force_n - F) <= 1e-3 * F, r
        assert r.newton_iterations <= 40


def test_medial_share(run_cocr):
    """The ISO load line is 7 % of the tray width medial: lever rule (21 + 4.97) / 42 = 0.618."""
    for r in run_cocr.records:
        assert 0.5 < r.medial_share < 0.75, r.medial_share


def test_micromotion_finite_and_larger_medially(run_cocr):
    res = run_cocr
    cyc = res.cycles[0]
    for r in res.records:
        assert all(math.isfinite(v) for v in (r.ap_micromotion_medial_um, r.ap_micromotion_lateral_um,
                                               r.ml_micromotion_um, r.ie_micromotion_deg))
    assert cyc.ap_range_medial_um > cyc.ap_range_lateral_um > 0
    cum = res.cumulative_micromotion_mm
    assert np.all(np.isfinite(cum)) and cum.max() > 0
    x = res.fields["backside"]["points_mm"][:, 0]
    na = res.fields["backside"]["nodal_area_mm2"]
    med, lat = x > 0, x < 0
    assert (cum[med] * na[med]).sum() / na[med].sum() > (cum[lat] * na[lat]).sum() / na[lat].sum()


def test_field_layout(run_cocr):
    F = len(FRAMES)
    for surf in ("articular", "backside"):
        d = run_cocr.fields[surf]
        n = len(d["node_ids"])
        assert d["pressure_mpa"].shape == (F, n) and d["gap_mm"].shape == (F, n)
        for k in ("slip_mm", "shear_traction_mpa", "displacement_mm"):
            assert d[k].shape == (F, n, 3)
        assert d["nodal_area_mm2"].shape == (n,)
        assert np.all(d["pressure_mpa"] >= 0)
    # the articular pressure carries the load: sum p * NA ~ F (vertex quadrature = nodal areas)
    d = run_cocr.fields["articular"]
    for k, (_, kin) in enumerate(FRAMES):
        fz = (d["pressure_mpa"][k] * d["nodal_area_mm2"]).sum()
        assert 0.8 * kin.axial_force_n < fz < 1.25 * kin.axial_force_n


def test_rough_tray_less_backside_micromotion(run_cocr, run_ti):
    """mu 0.5 (grit-blasted Ti) against 0.04 (polished CoCr): less backside sliding."""
    assert run_ti.error is None, run_ti.error
    a, b = run_cocr.cycles[0], run_ti.cycles[0]
    assert b.mean_cumulative_um < a.mean_cumulative_um
    assert b.ap_range_medial_um < a.ap_range_medial_um


def _strict(max_it, cutbacks):
    d = _cfg().model_dump()
    d["solver"]["max_newton_iterations"], d["solver"]["max_cutbacks"] = max_it, cutbacks
    return KneeRunConfig.model_validate(d)


#: a first frame (31 Newton iterations with the free-ML search) and a large jump (more than 40 from
#: the start: 42 since G2 holds the friction moment, more than 60 before; the default budget converges it)
JUMP = [(1, Kinematics(0.0, 800.0, 0.0, 0.0)), (2, Kinematics(30.0, 3000.0, -8.0, -8.0)),
        (3, Kinematics(3.0, 1200.0, -1.0, 0.0))]


def test_stop_names_the_frame(mesh):
    """A frame that cannot converge stops the run with its name; earlier frames are kept."""
    res = run_knee_gait(_strict(40, 0), mesh, frames=JUMP[:2], cycles=1)
    assert res.error is not None
    assert "frame 2" in str(res.error) and "3000.0 N" in str(res.error)
    assert [r.frame for r in res.records] == [1]


def test_cutback_recovers_with_history_revert(mesh):
    """With a tight Newton budget the first frame is cut back, and the sub-steps still reach equilibrium."""
    res = run_knee_gait(_strict(10, 4), mesh, frames=FRAMES[:2], cycles=1)
    assert res.error is None, res.error
    r = res.records[0]
    assert r.cutbacks >= 1 and r.substeps >= 2
    for r, (_, kin) in zip(res.records, FRAMES[:2]):
        assert abs(r.force_residual_n) <= 1e-5 * kin.axial_force_n
        assert abs(r.tray_force_n - kin.axial_force_n) <= 1e-3 * kin.axial_force_n


def test_rerun_resumes_from_checkpoint(mesh, tmp_path):
    """A stopped run keeps its converged frames in the checkpoint; the rerun continues after them
    and ends in the same state as a run that never stopped."""
    from tkrwear_cli.fem.knee import GaitCheckpoint

    frames = JUMP
    ck = GaitCheckpoint(tmp_path / "ck", key="test")
    stopped = run_knee_gait(_strict(40, 0), mesh, frames=frames, cycles=1, checkpoint=ck)
    assert stopped.error is not None and "frame 2" in str(stopped.error)
    assert [r.frame for r in stopped.records] == [1]
    resumed = run_knee_gait(_strict(40, 4), mesh, frames=frames, cycles=1, checkpoint=ck)
    assert resumed.error is None, resumed.error
    assert resumed.resumed_from == {"cycle": 1, "frame": 2}
    straight = run_knee_gait(_strict(40, 4), mesh, frames=frames, cycles=1)
    assert [r.frame for r in resumed.records] == [1, 2, 3]
    for a, b in zip(resumed.records, straight.records):
        assert a.ap_micromotion_medial_um == pytest.approx(b.ap_micromotion_medial_um, rel=1e-9, abs=1e-9)
        assert a.depth_medial_mm == pytest.approx(b.depth_medial_mm, rel=1e-12)
    assert np.allclose(resumed.cumulative_micromotion_mm, straight.cumulative_micromotion_mm, rtol=1e-9, atol=1e-15)
    # another key (other mesh or physics) is not resumed from
    other = GaitCheckpoint(tmp_path / "ck", key="other")
    assert other.load(__import__("mpi4py").MPI.COMM_WORLD) is None


def test_viscoelastic_insert_creeps_under_a_held_load(mesh):
    """material.name = viscoelastic through the gait solver: at a held 2000 N the femur sinks frame by frame
    (Prony relaxation over dt = cycle_time / n_frames per frame) at a falling rate. The linear elastic insert
    sinks too, by a tenth as much: the friction law acts on the slip increment of each frame, so the shear
    that friction held in the last frame is released and rebuilt (docs/knee_gait.md, limitations)."""
    held = [(k, Kinematics(0.0, 2000.0, 0.0, 0.0)) for k in range(1, 5)]
    depth = {}
    for mat in ("viscoelastic", "linear_elastic"):
        res = run_knee_gait(_cfg(material=mat), mesh, frames=held, cycles=1)
        assert res.error is None, res.error
        depth[mat] = np.array([r.depth_medial_mm for r in res.records])
        for r in res.records:
            assert abs(r.force_residual_n) <= 1e-5 * 2000.0
    ve, le = np.diff(depth["viscoelastic"]), np.diff(depth["linear_elastic"])
    assert np.all(ve > 5 * np.abs(le)) and np.all(ve > 5e-4 * depth["viscoelastic"][0]), depth
    assert np.all(np.diff(ve) < 0), ve  # the creep rate falls


def test_warm_start_on_a_worn_insert(mesh, run_cocr, tmp_path):
    """A worn insert (same topology, articular nodes moved 10 um down) continues from the unworn run's final
    state: no seating, fewer Newton iterations, and the same cycle as a cold run's second cycle."""
    from tkrwear_cli.wear.geometry_update import read_tagged_msh, write_worn_msh

    base = read_tagged_msh(mesh)
    P = base.points.copy()
    P[P[:, 2] > 6.0, 2] -= 0.01
    worn = write_worn_msh(mesh, P, tmp_path / "worn.msh")
    warm = run_knee_gait(_cfg(), worn, frames=FRAMES, cycles=1, warm_start=run_cocr.final_state)
    cold = run_knee_gait(_cfg(), worn, frames=FRAMES, cycles=2)
    assert warm.error is None and cold.error is None
    assert warm.warm_started and warm.seating == [] and cold.seating
    it_warm = sum(r.newton_iterations for r in warm.records)
    it_cold = sum(r.newton_iterations for r in cold.records if r.cycle == 1)
    assert it_warm < 0.8 * it_cold, (it_warm, it_cold)
    a, b = warm.cycles[-1], cold.cycles[-1]
    assert a.ap_max_medial_um == pytest.approx(b.ap_max_medial_um, rel=0.02)
    # 3 %: measured 23.10 against 22.44 um (2.9 %) since G2 holds the friction moment (within 2 % before)
    assert a.mean_cumulative_um == pytest.approx(b.mean_cumulative_um, rel=0.03)
    for r, (_, kin) in zip(warm.records, FRAMES):
        assert abs(r.force_residual_n) <= 1e-5 * kin.axial_force_n


def test_free_femur_ml_reaches_ml_force_equilibrium(mesh, run_cocr):
    """The default (gait.femur_ml unset: free on the deformable gait): the femur's ML position is found by
    equilibrium and its ML contact force vanishes; femur_ml = fixed holds it at 0 and records the ML reaction."""
    assert _cfg().gait.femur_ml is None
    for r, (_, kin) in zip(run_cocr.records, FRAMES):
        F = kin.axial_force_n
        assert abs(r.ml_force_residual_n) <= 1e-5 * F, r
        assert abs(r.force_residual_n) <= 1e-5 * F and abs(r.tray_force_n - F) <= 1e-3 * F
    assert max(abs(r.ml_translation_mm) for r in run_cocr.records) > 1e-3  # the femur moves ML in the dish
    d = _cfg().model_dump()
    d["gait"]["femur_ml"] = "fixed"
    held = run_knee_gait(KneeRunConfig.model_validate(d), mesh, frames=FRAMES, cycles=1)
    assert held.error is None, held.error
    assert all(r.ml_translation_mm == 0.0 for r in held.records)
    assert max(abs(r.ml_force_residual_n) for r in held.records) > 1e-3  # ... held by an ML reaction

def test_ml_force_sensitivity_of_the_equilibrium_matches_a_finite_difference(mesh):
    """dG3/dt_x from the Schur complement of the contact tangent (the free-ML search's Newton slope)
    equals the change of the ML force between two equilibria with the femur held 0.01 um apart (below the
    0.1 um friction regularisation, so that both sit on the same branch of the regularised Coulomb law;
    measured: -18186 against -18182 N/mm)."""
    from tkrwear_cli.fem.knee import KneeGaitModel

    model = KneeGaitModel(_cfg(), mesh, prefix="tkw_ml_fd_")
    run_knee_gait(_cfg(), mesh, frames=FRAMES[:2], cycles=1, model=model)  # committed at 2000 N
    kin = FRAMES[1][1]
    model.set_target(kin)
    sol, tgt = model.solver, model._targets(kin)
    opts = dict(tol_r=1e-9 * kin.axial_force_n, tol_g=[1e-9 * kin.axial_force_n] * 3, max_it=30, held=[2],
                on_singular=model.recontact_step)
    x0 = float(model.c_par[2].value)
    res0 = sol.solve(tgt, **opts, min_it=1)
    slope = sol.reduced_sensitivity([2])[0][0, 0]
    h = 1e-5
    model.c_par[2].value = x0 + h
    res1 = sol.solve(tgt, **opts, min_it=1)
    assert res0.converged and res1.converged
    fd = (res1.g_residuals[2] - res0.g_residuals[2]) / h
    assert slope < 0  # the dish pushes a displaced femur back
    assert slope == pytest.approx(fd, rel=1e-3), (slope, fd)


def test_a_gait_run_closes_the_model_it_builds_and_leaves_a_given_one_open(mesh, monkeypatch):
    """Issue 13: ``run_knee_gait`` destroys the PETSc objects (KSP with the MUMPS factors, tangent, vectors) of
    the model it builds before it returns; under MPI Python's collector does not free them
    (tests/scenario/test_mpi.py). A model passed in stays usable until its owner closes it."""
    import tkrwear_cli.fem.knee.driver as driver

    built = []

    class Recording(driver.KneeGaitModel):
        def __init__(self, *args, **kw):
            super().__init__(*args, **kw)
            built.append(self)

    def handles(m):
        return [o.handle for o in m.solver.petsc_objects()]

    monkeypatch.setattr(driver, "KneeGaitModel", Recording)
    assert run_knee_gait(_cfg(), mesh, frames=FRAMES[:1], cycles=1, seat_steps=1).error is None
    given = Recording(_cfg(), mesh, prefix="tkw_close_")
    assert run_knee_gait(_cfg(), mesh, frames=FRAMES[:1], cycles=1, seat_steps=1, model=given).error is None
    assert len(built) == 2
    assert all(h == 0 for h in handles(built[0])), handles(built[0])
    assert all(h != 0 for h in handles(given))
    with given:
        pass
    assert all(h == 0 for h in handles(given))


def test_written_pressure_is_the_solved_law(mesh):
    """The fields are those of the solved law (its activation gap G_ACT included): on the backside plane,
    the assembled contact force of the law (vertex quadrature, as the forms) equals sum_i p_i A_i of the
    written pressure and nodal areas, to rounding."""
    import ufl
    from dolfinx import fem

    from tkrwear_cli.fem.knee import KneeGaitModel
    from tkrwear_cli.fem.knee.forms import contact_law

    cfg = _cfg()
    model = KneeGaitModel(cfg, mesh)
    res = run_knee_gait(cfg, mesh, frames=FRAMES[:2], cycles=1, model=model)
    f = res.fields["backside"]
    written = float(np.sum(f["pressure_mpa"][-1] * f["nodal_area_mm2"]))
    plane = model.tray_pieces[0]
    tag = int(plane.acts_on)
    ds = ufl.Measure("ds", domain=model.msh, subdomain_data=model.facet_tags,
                     metadata={"quadrature_degree": 1, "quadrature_rule": "vertex"})
    g, _ = plane.gap_ufl(ufl.SpatialCoordinate(model.msh) + model.u)
    law = contact_law(model.k_n, model.mu_b, model.eps)
    assembled = fem.assemble_scalar(fem.form(law.pressure_ufl(g) * ds(tag)))
    assert written == pytest.approx(assembled, rel=1e-9)
    assert written > 0.5 * 2000.0  # the backside carries most of the 2000 N
    # without the activation gap the written sum would be off by k_n G_ACT A_contact
    on = f["pressure_mpa"][-1] > 0
    shift = model.k_n * 1e-6 * float(np.sum(f["nodal_area_mm2"][on]))
    assert shift > 1e-6 * written


def _p1_strain(points, tets, u):
    """Small strain of each P1 tetrahedron from its four nodal displacements (independent of the solver)."""
    X, U = points[tets], u[tets]  # (m, 4, 3)
    dX, dU = X[:, 1:] - X[:, :1], U[:, 1:] - U[:, :1]  # rows: edges
    grad = np.linalg.solve(dX, dU).transpose(0, 2, 1)  # du_i/dx_j
    return 0.5 * (grad + grad.transpose(0, 2, 1))


def _von_mises_principal(s33):
    e = np.linalg.eigvalsh(s33)
    return np.sqrt(0.5 * ((e[:, 0] - e[:, 1]) ** 2 + (e[:, 1] - e[:, 2]) ** 2 + (e[:, 2] - e[:, 0]) ** 2))


def test_insert_stress_is_hookes_law_of_the_written_displacement(run_cocr):
    """Linear elastic run, default frames (nearest to 13 and 45 %: the last of FRAMES, 6 %): each cell's
    stress equals lambda tr(eps) I + 2 mu eps of the P1 strain recomputed here from the gathered nodal
    displacement (checks the cell and node maps of the gather), von Mises equals the principal-stress
    formula, and the displacement at the articular nodes equals the surface field's."""
    from tkrwear_cli.materials.registry import make_material

    st = run_cocr.insert_stress
    assert sorted(st["frames"]) == [len(FRAMES) - 1]
    pct, f = st["frames"][len(FRAMES) - 1]
    assert pct == FRAMES[-1][0] and f["equivalent_plastic_strain"] is None  # elastic: no plastic strain
    pts, tets, u = st["points_mm"], st["tets"], f["displacement_mm"]
    m = make_material("linear_elastic")
    lam, mu = m.E_mpa * m.nu / ((1 + m.nu) * (1 - 2 * m.nu)), m.E_mpa / (2 * (1 + m.nu))
    eps = _p1_strain(pts, tets, u)
    sig = lam * np.trace(eps, axis1=1, axis2=2)[:, None, None] * np.eye(3) + 2 * mu * eps
    got = f["stress_mpa"].reshape(-1, 3, 3)
    assert np.abs(got - sig).max() <= 1e-8 * np.abs(sig).max()
    assert np.allclose(f["von_mises_mpa"], _von_mises_principal(got), rtol=1e-9, atol=1e-9)
    a = run_cocr.fields["articular"]
    idx = np.searchsorted(st["node_ids"], a["node_ids"])
    assert np.array_equal(st["node_ids"][idx], a["node_ids"])
    assert np.allclose(u[idx], a["displacement_mm"][-1], atol=1e-12)
    assert f["von_mises_mpa"].max() > 0.1


def test_insert_plastic_strain_at_chosen_frames_is_the_j2_state(mesh):
    """J2 at gait.stress_frames_percent = [2, 4]: those frames only; the cell plastic strain's max is the
    frame record's max_plastic_strain, and no cell lies outside the yield surface (q <= sigma_y(p))."""
    from tkrwear_cli.materials.registry import make_material

    cfg = amk_config(mesh={"size_contact_mm": 2.5}, material={"name": "j2"},
                     gait={"stress_frames_percent": [2.0, 4.0]})
    res = run_knee_gait(cfg, mesh, frames=FRAMES, cycles=1)
    assert res.error is None, res.error
    st = res.insert_stress
    assert sorted(st["frames"]) == [1, 3]
    j2 = make_material("j2")
    for i, (pct, f) in st["frames"].items():
        assert pct == FRAMES[i][0]
        p = f["equivalent_plastic_strain"]
        assert p.min() >= 0 and p.max() == pytest.approx(res.records[i].max_plastic_strain, rel=1e-12)
        assert np.all(f["von_mises_mpa"] <= j2.hardening.yield_stress(p) * (1 + 1e-9))
    assert max(f["equivalent_plastic_strain"].max() for _, f in st["frames"].values()) > 0  # it yields


def test_insert_stress_files_open_in_meshio(run_cocr, tmp_path):
    """``io.fieldfiles.write_insert_stress`` (what simulate writes): the single grid opens with meshio.read
    and holds the named fields; the time series' times are the frames' percents; the point field
    contact_pressure_mpa is the surface fields' pressure at that frame."""
    import meshio

    from tkrwear_cli.io.fieldfiles import write_insert_stress

    files, out = write_insert_stress(tmp_path, run_cocr.insert_stress, run_cocr.fields)
    (row,) = out["frames"]
    assert row["percent"] == FRAMES[-1][0] and row["max_equivalent_plastic_strain"] is None
    m = meshio.read(tmp_path / row["file"])
    assert set(m.point_data) == {"contact_pressure_mpa", "displacement_mm"}
    assert set(m.cell_data) == {"von_mises_mpa", "stress_mpa"}  # elastic: no plastic strain field
    st = run_cocr.insert_stress
    assert np.array_equal(m.cell_data["von_mises_mpa"][0], st["frames"][len(FRAMES) - 1][1]["von_mises_mpa"])
    assert row["max_von_mises_mpa"] == pytest.approx(float(m.cell_data["von_mises_mpa"][0].max()), rel=1e-15)
    for surf in ("articular", "backside"):
        f = run_cocr.fields[surf]
        idx = np.searchsorted(st["node_ids"], f["node_ids"])
        assert np.array_equal(m.point_data["contact_pressure_mpa"][idx], f["pressure_mpa"][-1])
    with meshio.xdmf.TimeSeriesReader(tmp_path / "insert_stress.xdmf") as r:
        r.read_points_cells()
        assert [r.read_data(k)[0] for k in range(r.num_steps)] == [float(FRAMES[-1][0])]
    assert "insert_stress.xdmf" in files
