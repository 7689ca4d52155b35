"""The knee gait with ``contact.friction_law = "return_map"`` (coarse P1 insert, grit-blasted Ti tray).

The written backside traction is the committed state of the forms (NumPy twin = UFL twin), obeys
Coulomb's cone with both stuck and sliding nodes, and the state goes through a checkpoint.
"""

import numpy as np
import pytest

import dolfinx_solver  # noqa: F401  (before dolfinx)
from tkrwear_cli.fem.knee import Kinematics, KneeGaitModel, run_knee_gait

from conftest import amk_config, insert_mesh

FRAMES = [(1, Kinematics(0.0, 800.0, 0.0, 0.0)), (2, Kinematics(0.0, 2000.0, 0.0, 0.0)),
          (3, Kinematics(4.0, 2000.0, -1.0, -2.0))]


def _cfg(law="return_map"):
    # k_t = 0.1 k_n: with k_t = k_n the bordered Newton did not converge on this tray at frame 3
    return amk_config(mesh={"size_contact_mm": 2.5}, material={"name": "j2"},
                      contact={"tray_finish": "ti_grit_blasted", "friction_law": law,
                               "tangential_stiffness_factor": 0.1})


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    cfg = _cfg()
    mesh = insert_mesh(tmp_path_factory, cfg)
    model = KneeGaitModel(cfg, mesh)
    res = run_knee_gait(cfg, mesh, frames=FRAMES, cycles=1, model=model)
    return model, res


def test_backside_traction_is_the_committed_state_and_obeys_the_cone(run):
    model, res = run
    assert res.error is None and len(res.records) == len(FRAMES)
    plane = model.tray_pieces[0]
    state = model.friction_states[int(plane.acts_on)]
    committed = model.s_back.sample(state.t_old)  # UFL law at the vertices, committed after the last frame
    b = res.fields["backside"]
    t, p = b["shear_traction_mpa"][-1], b["pressure_mpa"][-1]  # NumPy law, written before the commit
    assert np.allclose(t, committed, atol=1e-9 * np.abs(committed).max())
    mu = model.mu_b
    on = p > 0
    ratio = np.linalg.norm(t[on], axis=1) / (mu * p[on])
    assert ratio.max() <= 1 + 1e-9
    assert (ratio < 0.99).sum() > 5 and (ratio > 1 - 1e-9).sum() > 5  # stuck and sliding nodes
    # no traction off contact, and the traction is tangential to the tray plane (normal z)
    assert np.abs(b["shear_traction_mpa"][-1][~on]).max(initial=0) == 0.0
    assert np.abs(t[:, 2]).max() < 1e-9 * np.abs(t).max()


def test_friction_state_goes_through_the_checkpoint(run):
    model, _ = run
    d = model.state_dict()
    assert set(d["friction"]) == set(model.friction_states) and len(d["friction"]) >= 2
    before = {k: v.copy() for k, v in d["friction"].items()}
    for st in model.friction_states.values():
        st.reset()
    model.load_state(d)
    for tag, st in model.friction_states.items():
        assert np.array_equal(st.t_old.x.array, before[tag])
    with pytest.raises(ValueError, match="friction state"):
        model.load_state({**d, "friction": {}})

