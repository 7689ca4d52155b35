"""Restart files of a gait run (per MPI rank), written after every converged frame."""

from __future__ import annotations

from pathlib import Path

from mpi4py import MPI


class GaitCheckpoint:
    """Restart files of a gait run, one per MPI rank: ``<dir>/gait_rank<r>of<n>.pkl``.

    Written after every converged frame (temp file, then rename), so a stop or a crash
    loses at most the frame in progress. ``key`` identifies the run (mesh, physics, rank
    count); a file with another key is ignored. Pickle: read only checkpoints this tool
    wrote.
    """

    def __init__(self, directory, key: str):
        self.dir, self.key = Path(directory), str(key)

    def _path(self, comm) -> Path:
        return self.dir / f"gait_rank{comm.rank}of{comm.size}.pkl"

    def save(self, comm, payload: dict) -> None:
        import pickle

        self.dir.mkdir(parents=True, exist_ok=True)
        p = self._path(comm)
        tmp = p.with_suffix(".tmp")
        with open(tmp, "wb") as f:
            pickle.dump({"key": self.key, "payload": payload}, f, protocol=pickle.HIGHEST_PROTOCOL)
        tmp.replace(p)

    def load(self, comm) -> dict | None:
        """The saved payload when every rank has one with this key, else None."""
        import pickle

        p, d = self._path(comm), None
        if p.is_file():
            try:
                with open(p, "rb") as f:
                    d = pickle.load(f)
            except (OSError, EOFError, pickle.UnpicklingError):
                d = None
        ok = d is not None and d.get("key") == self.key
        if comm.allreduce(int(ok), MPI.MIN) == 0:
            return None
        return d["payload"]

    def clear(self, comm) -> None:
        self._path(comm).unlink(missing_ok=True)
