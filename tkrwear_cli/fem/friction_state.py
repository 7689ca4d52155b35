"""The one adapter of a stateful friction law to DOLFINx: its committed traction as a P1 Function.

A law of :mod:`tkrwear_cli.contact.friction` with ``has_state`` (the return map) reads the
committed tangential traction t_old (MPa) of its contact surface. :class:`FrictionState` holds it
as a P1 vector Function ``t_old`` on the cells next to the surface's facets; the forms use it in
UFL, :meth:`commit` sets it to the converged step's t_T (the same UFL expression interpolated at
the vertices), :meth:`augment` moves it towards that t_T without committing (the Uzawa multiplier
update of an augmented-Lagrangian step, over-relaxed by a factor rho), :meth:`revert` restores the committed value on a cut-back, and ``array`` / ``load`` carry it
through checkpoints.

Exactness (labelled): with vertex quadrature on the contact facets and P1 displacements the
integrand is evaluated at the vertices, where a P1 Function equals its nodal value, so the
committed state is the traction the forms used at every quadrature point. With Gauss
quadrature (P2 displacements) it would be an interpolation; the solvers refuse that combination.
"""

from __future__ import annotations

import numpy as np
from dolfinx import fem, mesh as dmesh
from mpi4py import MPI


class FrictionState:
    """Committed tangential traction (MPa) of one contact surface, a P1 vector Function.

    Parameters
    ----------
    V1 : fem.FunctionSpace
        P1 vector space of the deformable part.
    facet_tags : dolfinx.mesh.MeshTags
        Facet tags of the mesh.
    tags : iterable of int
        Tags of the surface's facets.
    name : str
        Name of the Function (written in checkpoints and debug output).
    """

    def __init__(self, V1, facet_tags, tags, name: str = "friction_traction_mpa"):
        msh = V1.mesh
        fdim = msh.topology.dim - 1
        msh.topology.create_connectivity(fdim, fdim + 1)
        facets = np.unique(np.concatenate([facet_tags.find(int(t)) for t in tags])).astype(np.int32)
        self.cells = np.unique(dmesh.compute_incident_entities(msh.topology, facets, fdim, fdim + 1)).astype(np.int32)
        self.V1 = V1
        self.t_old = fem.Function(V1, name=name)
        self._tmp = fem.Function(V1)
        self._committed = np.zeros_like(self.t_old.x.array)
        self._expr = None
        self._expr_stuck = None
        self._tmp_stuck = fem.Function(V1)

    def bind(self, tangential_traction_ufl, stuck_ufl=None) -> None:
        """Compile the UFL t_T (MPa) of the forms that :meth:`commit` interpolates (once: one state
        belongs to one contact law on one surface); ``stuck_ufl`` (1 at stuck points, else 0)
        restricts :meth:`augment`'s measure to the stuck points (None: every point)."""
        if self._expr is not None:
            raise RuntimeError("FrictionState bound twice: two contact terms would share one committed traction")
        self._expr = fem.Expression(tangential_traction_ufl, self.V1.element.interpolation_points)
        if stuck_ufl is not None:
            self._expr_stuck = fem.Expression(stuck_ufl * (tangential_traction_ufl - self.t_old),
                                              self.V1.element.interpolation_points)

    def _evaluate(self) -> None:
        if self._expr is None:
            raise RuntimeError("FrictionState used before bind")
        self._tmp.x.array[:] = 0.0
        self._tmp.interpolate(self._expr, cells0=self.cells)
        self._tmp.x.scatter_forward()

    def augment(self, relaxation: float = 1.0) -> float:
        """Uzawa update of the multiplier lambda = t_old, not committed:
        ``lambda <- lambda + rho (t_T - lambda)`` with rho = ``relaxation`` (1: lambda <- t_T).

        Returns max |t_T - lambda| (MPa) over the mesh's stuck points (all points if bound without
        ``stuck_ufl``; all ranks) before the update: divided by k_t it is the largest motion (mm) a
        stuck node still has in the current solve (0 at the
        fixed point, where t_T = lambda - k_t ds_T gives ds_T = 0 for every stuck node; the fixed
        point does not depend on rho). Over-relaxation (labelled): for one stuck node held by a
        structural stiffness K the error contracts by ``|1 - rho k_t / (K + k_t)|`` per update,
        below 1 for every K > 0 when rho < 2 (rho = 1: K / (K + k_t)).
        """
        self._evaluate()
        d = self._tmp.x.array - self.t_old.x.array
        if self._expr_stuck is not None:
            self._tmp_stuck.x.array[:] = 0.0
            self._tmp_stuck.interpolate(self._expr_stuck, cells0=self.cells)
            local = float(np.max(np.abs(self._tmp_stuck.x.array), initial=0.0))
        else:
            local = float(np.max(np.abs(d), initial=0.0))
        self._prev = self.t_old.x.array.copy()
        if relaxation == 1.0:
            self.t_old.x.array[:] = self._tmp.x.array  # exactly t_T (the plain Uzawa update)
        else:
            self.t_old.x.array[:] += float(relaxation) * d
        return self.V1.mesh.comm.allreduce(local, op=MPI.MAX)

    def undo_augment(self) -> None:
        """Back to the multiplier before the last :meth:`augment` (the one the current state solved with)."""
        self.t_old.x.array[:] = self._prev

    def commit(self) -> None:
        """t_old <- t_T of the current (converged) state at the surface's vertices; committed."""
        self._evaluate()
        self.t_old.x.array[:] = self._tmp.x.array
        self._committed[:] = self._tmp.x.array

    def revert(self) -> None:
        """Back to the committed traction (after Uzawa updates of a step that is cut back)."""
        self.t_old.x.array[:] = self._committed

    def reset(self) -> None:
        """No committed traction (the unloaded start)."""
        self.t_old.x.array[:] = 0.0
        self._committed[:] = 0.0

    @property
    def array(self) -> np.ndarray:
        """A copy of this rank's committed values (for a checkpoint)."""
        return self.t_old.x.array.copy()

    def load(self, values: np.ndarray) -> None:
        """Make ``values`` (from :attr:`array`) the committed traction."""
        if values.shape != self.t_old.x.array.shape:
            raise ValueError("checkpoint: the friction state does not match this model's partition")
        self.t_old.x.array[:] = values
        self._committed[:] = values
