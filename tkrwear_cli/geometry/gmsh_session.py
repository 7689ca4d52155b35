"""A context manager around the gmsh API so that gmsh is always finalized."""

import threading
from contextlib import contextmanager

import gmsh


@contextmanager
def gmsh_session(name: str = "tkrwear", verbosity: int = 0, threads: int = 1):
    """Initialise gmsh, yield the module, finalise it even on error.

    Parameters
    ----------
    name : model name.
    verbosity : gmsh ``General.Verbosity`` (0 silent ... 5 debug).
    threads : gmsh ``General.NumThreads``; 1 keeps meshes reproducible.
    """
    # Ctrl-C handling needs the main thread: a Dask worker runs its task in another one
    gmsh.initialize(readConfigFiles=False, interruptible=threading.current_thread() is threading.main_thread())
    try:
        gmsh.option.setNumber("General.Terminal", 1 if verbosity > 0 else 0)
        gmsh.option.setNumber("General.Verbosity", verbosity)
        gmsh.option.setNumber("General.NumThreads", threads)
        # Delaunay 3D: the HXT mesher gave different meshes for identical settings.
        gmsh.option.setNumber("Mesh.Algorithm3D", 1)
        gmsh.model.add(name)
        yield gmsh
    finally:
        gmsh.finalize()
