"""The wear stages under ``mpirun -n N``: rank 0 runs the wear loops, the other ranks serve its FE gait runs.

predict and identify-k keep their loops (geometry updates, k matching, files) on rank 0 alone; only
``knee_fields`` is collective. Rank 0 asks for every gait run through a :class:`GaitRanks` and the other
ranks answer in :func:`serve_gait_runs`. Each loop (a predict condition, an identify-k implant) is a
``key`` with its own chain of warm-start states on every rank. Messages (``comm.bcast`` from rank 0):

* ``("run", key, mesh)``: ``knee_fields`` on the mesh with the key's chain (collective), then every
  rank's final state gathered on rank 0 (``chain["rank_states"]``, saved with the loop's checkpoint);
* ``("states", key)``: set the key's warm-start state from ``comm.scatter`` (the simulate stage's
  states of ``knee.unworn_from_simulate``, the unworn run's, or a resumed checkpoint's);
* ``("done",)``: the stage ended (normally or not).

A gait that does not converge raises the same ``TkrwearError`` on every rank: the serving ranks wait
for rank 0's next message, which ends the loop and sends ``"done"``.
"""

from __future__ import annotations

from pathlib import Path

from tkrwear_cli.errors import TkrwearError


class GaitRanks:
    """Rank 0's side (also a serial run's, where every call is local): FE gait runs on all ranks."""

    def __init__(self, comm):
        self.comm = comm
        self.parallel = comm.size > 1

    def run(self, key, cfg, msh, chain: dict, progress=None):
        """``knee_fields(cfg, msh, chain=chain, progress=progress)`` on every rank; keeps their states."""
        from tkrwear_cli.stages.knee import knee_fields

        if self.parallel:
            self.comm.bcast(("run", key, str(msh)), root=0)
        out = knee_fields(cfg, msh, chain=chain, progress=progress)
        if self.parallel:
            chain["rank_states"] = self.comm.gather(chain.get("state"), root=0)
        return out

    def set_states(self, key, chain: dict, states: list | None) -> None:
        """The key's warm-start state on every rank: ``states[r]`` for rank r (None: no warm start)."""
        states = list(states) if states is not None else [None] * self.comm.size
        chain["state"] = states[0]
        if self.parallel:
            chain["rank_states"] = states
            self.comm.bcast(("states", key), root=0)
            self.comm.scatter(states, root=0)

    def done(self) -> None:
        if self.parallel:
            self.comm.bcast(("done",), root=0)


def on_ranks(comm, configs: dict, rank0):
    """A wear stage's body under ``comm``: ``rank0(ranks)`` on rank 0 with its :class:`GaitRanks` (``"done"`` is
    sent after it, however it ends) and :func:`serve_gait_runs` of ``configs`` on the other ranks (they return {})."""
    if comm.rank != 0:
        serve_gait_runs(configs, comm)
        return {}
    ranks = GaitRanks(comm)
    try:
        return rank0(ranks)
    finally:
        ranks.done()


def serve_gait_runs(configs: dict, comm) -> None:
    """Ranks > 0: take part in every FE gait run rank 0 asks for (module docstring) until ``"done"``.

    ``configs``: the run configuration of every key rank 0 may send. Any error other than a gait's
    ``TkrwearError`` ends this process (and mpirun's job).
    """
    from tkrwear_cli.stages.knee import knee_fields

    chains: dict = {}
    while True:
        msg = comm.bcast(None, root=0)
        if msg[0] == "done":
            return
        chain = chains.setdefault(msg[1], {})
        if msg[0] == "states":
            chain["state"] = comm.scatter(None, root=0)
            continue
        try:
            knee_fields(configs[msg[1]], Path(msg[2]), chain=chain, progress=None)
        except TkrwearError:  # on every rank alike; rank 0's loop ends and sends "done"
            continue
        comm.gather(chain.get("state"), root=0)


def rank_key() -> dict:
    """The part of a wear loop's restart key that says how many ranks its carried states are split over
    (empty for a serial run, whose keys it leaves as they were)."""
    from mpi4py import MPI

    return {"mpi_ranks": MPI.COMM_WORLD.size} if MPI.COMM_WORLD.size > 1 else {}


def start_ranks(comm, stage: str, run_dir: Path, cfg) -> None:
    """Before the first message: refuse the serial rigid-body fast path under mpirun (one line, every rank
    alike), then PETSc's initialisation (on the FE stack's first import), which is collective."""
    if comm.size == 1:
        return
    if cfg.material.is_rigid:
        from tkrwear_cli.stages.runconfig import CONFIG_FILE

        raise TkrwearError(f"{Path(run_dir) / 'mesh' / CONFIG_FILE}: material.name = {cfg.material.name!r} is the "
                           f"serial rigid-body fast path: run `tkrwear {stage}` without mpirun")
    import tkrwear_cli.fem.knee  # noqa: F401
