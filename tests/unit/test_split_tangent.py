"""The split tangent (fem/split_tangent.py) is the one-pass assembly of the Jacobian up to round-off (issue 13).

A unit box of P1 tetrahedra under a J2 material with a quadrature tangent that differs from the elastic one on
some cells (a plastic zone), on more than half of them with one common tangent (a reference change), and on
more than half with different tangents (the whole form), plus a facet term: each time the assembled matrix
equals the one-pass assembly of cell_stiffness(C_q) + facet term to 1e-14 of its norm (MPI-reduced norms).
"""

import numpy as np
import pytest
import ufl

import dolfinx_solver  # noqa: F401  (before dolfinx)
from dolfinx import fem, mesh
from dolfinx.fem import petsc as fpetsc
from mpi4py import MPI

from tkrwear_cli.fem.quadrature_material import QuadratureMaterial
from tkrwear_cli.fem.split_tangent import SplitTangent, cell_stiffness, reference_tangent
from tkrwear_cli.materials.registry import make_material


@pytest.fixture(scope="module")
def setup():
    msh = mesh.create_box(MPI.COMM_WORLD, [[0, 0, 0], [1, 1, 1]], [4, 4, 3], mesh.CellType.tetrahedron)
    V = fem.functionspace(msh, ("Lagrange", 1, (3,)))
    u = fem.Function(V)
    qm = QuadratureMaterial(make_material("j2"), u)
    v, du = ufl.TestFunction(V), ufl.TrialFunction(V)
    other = 1e3 * ufl.inner(du, v) * ufl.ds
    full = fem.form(cell_stiffness(qm.C_q, v, du, qm.dx) + other)
    split = SplitTangent(qm, V, other)
    return qm, full, split


def _difference(full, split):
    A1 = fpetsc.create_matrix(full)
    fpetsc.assemble_matrix(A1, full)
    A1.assemble()
    A2 = split.create_matrix()
    split.assemble(A2)
    A2.axpy(-1.0, A1)
    d, n = A2.norm(), A1.norm()
    A1.destroy()
    A2.destroy()
    return d / n


def test_elastic_plastic_cells_and_the_whole_form(setup):
    qm, full, split = setup
    C = qm.C_q.x.array.reshape(-1, 36)
    ref = reference_tangent(qm.material, qm.dt_s)
    C[:] = ref
    assert _difference(full, split) <= 1e-14 and split.last_changed_cells == 0
    rng = np.random.default_rng(MPI.COMM_WORLD.rank)
    some = rng.choice(len(C), len(C) // 10, replace=False)
    C[some] = ref * (1.0 - 0.3 * rng.random((len(some), 1)))  # a plastic zone: softer tangents
    assert _difference(full, split) <= 1e-14
    n_owned = qm.msh.topology.index_map(3).size_local
    assert split.last_changed_cells == MPI.COMM_WORLD.allreduce(int(np.sum(some < n_owned)), MPI.SUM) > 0
    C[:] = 0.7 * ref  # one tangent everywhere (a viscoelastic step): it becomes the reference
    assert _difference(full, split) <= 1e-14 and split.last_changed_cells == 0
    assert np.array_equal(split.c_ref.value, 0.7 * ref)
    C[:] = ref * (1.0 - 0.3 * rng.random((len(C), 1)))  # different tangents everywhere: the whole form
    assert _difference(full, split) <= 1e-14 and split.last_changed_cells == -1


def test_j2_elastic_points_have_the_reference_tangent_bitwise(setup):
    """Below yield the J2 update returns exactly the reference tangent: no cell is assembled twice for nothing."""
    qm, _, _ = setup
    mat = qm.material
    eps = np.zeros((5, 6))
    eps[:, 0] = np.linspace(0.0, 1e-4, 5)
    _, C, _ = mat.constitutive_update(eps, mat.initial_state(5), qm.dt_s)
    assert np.array_equal(C.reshape(5, 36), np.tile(reference_tangent(mat, qm.dt_s), (5, 1)))
