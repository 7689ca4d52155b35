"""The field files other tools read (docs/fields.md): NumPy archives and XDMF with HDF5 heavy data.

One place writes them for every stage:

* :func:`write_grid`: one uniform grid (``meshio.write``: XDMF 3 + ``<name>.h5`` beside it,
  gzip level 4), the form ``meshio.read`` and ParaView's "Xdmf3 Reader" open;
* :func:`write_time_series`: one mesh and a ``Temporal`` collection of steps with their time
  values (XDMF 3 + ``<name>.h5`` beside it), the layout of ``meshio.xdmf.TimeSeriesWriter`` and
  DOLFINx (steps include the mesh by ``xpointer``), read by ``meshio.xdmf.TimeSeriesReader`` and
  ParaView. Written here rather than with meshio's writer, which puts the ``.h5`` file in the
  current directory instead of beside the ``.xdmf`` file (meshio 5.3.5) and does not compress;
* :func:`cycle_aggregates`: the per-node figures of one gait cycle (or load history) that the
  single-grid ``fields_<surface>_cycle.xdmf`` carries;
* :func:`write_surface_fields`: ``fields_<surface>.npz`` (unchanged layout, for the wear stages),
  ``fields_<surface>.xdmf`` (the time series) and ``fields_<surface>_cycle.xdmf``.

HDF5 paths in the XDMF files are relative to the XDMF file (its folder can be moved or renamed).
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from tkrwear_cli.io.atomic import atomic_path

#: per-frame arrays of a surface field file (docs/fields.md) that the time series carries
FRAME_ARRAYS = ("pressure_mpa", "gap_mm", "slip_mm", "shear_traction_mpa", "displacement_mm")

_XDMF_TOPOLOGY = {"triangle": ("Triangle", 3), "tetra": ("Tetrahedron", 4)}


def _attribute_type(a: np.ndarray) -> str:
    if a.ndim == 1:
        return "Scalar"
    if a.ndim == 2 and a.shape[1] == 3:
        return "Vector"
    if a.ndim == 2 and a.shape[1] == 6:
        return "Tensor6"
    if a.ndim == 2 and a.shape[1] == 9:
        return "Tensor"
    return "Matrix"


def _number_type(a: np.ndarray) -> tuple[str, str]:
    if np.issubdtype(a.dtype, np.floating):
        return "Float", str(a.dtype.itemsize)
    if np.issubdtype(a.dtype, np.unsignedinteger):
        return "UInt", str(a.dtype.itemsize)
    return "Int", str(a.dtype.itemsize)


class _H5Items:
    """Datasets of one ``.h5`` file and the XDMF ``DataItem`` elements that point at them."""

    def __init__(self, h5):
        self.h5 = h5
        self.name = None
        self.count = 0

    def item(self, parent: ET.Element, array) -> ET.Element:
        a = np.ascontiguousarray(array)
        key = f"data{self.count}"
        self.count += 1
        self.h5.create_dataset(key, data=a, compression="gzip", compression_opts=4)
        nt, prec = _number_type(a)
        el = ET.SubElement(parent, "DataItem", DataType=nt, Dimensions=" ".join(map(str, a.shape)),
                           Format="HDF", Precision=prec)
        el.text = f"{self.name}:/{key}"
        return el


def _mesh_elements(grid: ET.Element, items: _H5Items, points, cells: dict) -> None:
    if len(cells) != 1:
        raise ValueError(f"write_time_series: one cell type per file, got {sorted(cells)}")
    (ctype, conn), = cells.items()
    name, nv = _XDMF_TOPOLOGY[ctype]
    conn = np.asarray(conn, dtype=np.int64)
    topo = ET.SubElement(grid, "Topology", TopologyType=name, NumberOfElements=str(len(conn)),
                         NodesPerElement=str(nv))
    items.item(topo, conn)
    geo = ET.SubElement(grid, "Geometry", GeometryType="XYZ")
    items.item(geo, np.asarray(points, dtype=float))


def _attributes(grid: ET.Element, items: _H5Items, data: dict, center: str) -> None:
    for key, v in (data or {}).items():
        a = np.asarray(v)
        att = ET.SubElement(grid, "Attribute", Name=key, AttributeType=_attribute_type(a), Center=center)
        items.item(att, a)


def write_time_series(path: Path, points, cells: dict, times, point_data: list[dict],
                      cell_data: list[dict] | None = None) -> list[Path]:
    """An XDMF 3 time series: one mesh, one step per time value; returns ``[xdmf, h5]``.

    Parameters
    ----------
    path : the ``.xdmf`` file; the heavy data go to ``path.with_suffix('.h5')``.
    points : (n, 3) coordinates, mm.
    cells : ``{"triangle" | "tetra": (m, nv) connectivity}`` (one cell type).
    times : (T,) increasing time values (the caller documents their meaning).
    point_data, cell_data : per step, ``{name: (n,) | (n, 3) | (n, 6) array}``.
    """
    import h5py

    path = Path(path)
    times = [float(t) for t in times]
    if len(point_data) != len(times) or (cell_data is not None and len(cell_data) != len(times)):
        raise ValueError("write_time_series: one point_data (and cell_data) dict per time value")
    if any(b <= a for a, b in zip(times, times[1:])):
        raise ValueError(f"write_time_series: time values must increase, got {times}")
    h5_path = path.with_suffix(".h5")
    root = ET.Element("Xdmf", Version="3.0", attrib={"xmlns:xi": "http://www.w3.org/2001/XInclude"})
    domain = ET.SubElement(root, "Domain")
    with atomic_path(h5_path) as tmp_h5:
        with h5py.File(tmp_h5, "w") as h5:
            items = _H5Items(h5)
            items.name = h5_path.name
            mesh = ET.SubElement(domain, "Grid", Name="mesh", GridType="Uniform")
            _mesh_elements(mesh, items, points, cells)
            series = ET.SubElement(domain, "Grid", Name="TimeSeries", GridType="Collection",
                                   CollectionType="Temporal")
            for k, t in enumerate(times):
                g = ET.SubElement(series, "Grid", Name=f"step_{k}", GridType="Uniform")
                ET.SubElement(g, "xi:include",
                              xpointer='xpointer(//Grid[@Name="mesh"]/*[self::Topology or self::Geometry])')
                ET.SubElement(g, "Time", Value=repr(t))
                _attributes(g, items, point_data[k], "Node")
                _attributes(g, items, None if cell_data is None else cell_data[k], "Cell")
    ET.indent(root)
    with atomic_path(path) as tmp:
        tmp.write_bytes(b'<?xml version="1.0"?>\n' + ET.tostring(root))
    return [path, h5_path]


def write_pvd(path: Path, points, cells: dict, times, point_data: list[dict]) -> list[Path]:
    """The same time series as a ParaView collection: ``path`` (``.pvd``) listing one VTU file per
    step in ``<stem>_vtu/step_NNN.vtu`` (binary, zlib; each opens alone in ``meshio.read``), with
    ``timestep`` = the time value. Returns the files written (the ``.pvd`` last)."""
    import meshio

    path = Path(path)
    folder = path.with_name(f"{path.stem}_vtu")
    folder.mkdir(parents=True, exist_ok=True)
    (kind, conn), = cells.items()
    root = ET.Element("VTKFile", type="Collection", version="0.1")
    coll = ET.SubElement(root, "Collection")
    written = []
    for k, (t, data) in enumerate(zip(times, point_data)):
        vtu = folder / f"step_{k:03d}.vtu"
        with atomic_path(vtu) as tmp:
            meshio.write(tmp, meshio.Mesh(points, [(kind, conn)], point_data=data), file_format="vtu",
                         binary=True, compression="zlib")
        ET.SubElement(coll, "DataSet", timestep=repr(float(t)), part="0", file=f"{folder.name}/{vtu.name}")
        written.append(vtu)
    ET.indent(root)
    with atomic_path(path) as tmp:
        tmp.write_bytes(b'<?xml version="1.0"?>\n' + ET.tostring(root))
    return written + [path]


def write_grid(path: Path, points, cells: dict, point_data: dict | None = None,
               cell_data: dict | None = None) -> list[Path]:
    """One uniform grid as XDMF 3 + HDF5 (``meshio.write``); returns ``[xdmf, h5]``.

    ``cell_data`` holds one array per name for the single cell block of ``cells``.
    """
    import meshio

    path = Path(path)
    blocks = [(k, np.asarray(v)) for k, v in cells.items()]
    if cell_data and len(blocks) != 1:
        raise ValueError("write_grid: cell data need a single cell block")
    mesh = meshio.Mesh(np.asarray(points, dtype=float), blocks,
                       point_data={k: np.asarray(v) for k, v in (point_data or {}).items()},
                       cell_data={k: [np.asarray(v)] for k, v in (cell_data or {}).items()})
    meshio.write(path, mesh, file_format="xdmf")
    return [path, path.with_suffix(".h5")]


def cycle_aggregates(fields: dict) -> dict:
    """Per-node figures of the F steps (gait frames) of one surface field file, with units in the names.

    With ``p[f, i]`` the pressure (MPa) and ``s[f, i] = |slip_mm[f, i, :2]|`` the slip length in the
    (x, y) plane (mm; the plane the wear stages slide in, docs/fields.md):

    * ``nodal_area_mm2``: seed eq. (17), copied;
    * ``max_pressure_mpa = max_f p``;
    * ``sliding_in_contact_mm = sum_f s [p > 0]``: sliding distance of the cycle while in contact;
    * ``pressure_x_sliding_mpa_mm = sum_f p s``: Archard's integrand, so that
      ``k / 1000 * sum_i (this x nodal_area_mm2)`` is the Archard volume of one cycle (k in mm^3/(N m));
    * ``max_shear_traction_mpa = max_f |shear_traction_mpa|``;
    * ``frames_in_contact = sum_f [p > 0]`` (int32);
    * ``cumulative_micromotion_um``: copied when the fields have it (knee backside).

    (:func:`write_surface_fields` adds ``node_id``, the node's 0-based index in ``part.msh``.)
    """
    p = np.asarray(fields["pressure_mpa"], dtype=float)
    s = np.linalg.norm(np.asarray(fields["slip_mm"], dtype=float)[..., :2], axis=2)
    on = p > 0
    out = {"nodal_area_mm2": np.asarray(fields["nodal_area_mm2"], dtype=float),
           "max_pressure_mpa": p.max(axis=0),
           "sliding_in_contact_mm": (s * on).sum(axis=0),
           "pressure_x_sliding_mpa_mm": (p * s).sum(axis=0),
           "frames_in_contact": on.sum(axis=0).astype(np.int32)}
    if "shear_traction_mpa" in fields:
        out["max_shear_traction_mpa"] = np.linalg.norm(np.asarray(fields["shear_traction_mpa"], float), axis=2).max(0)
    if "cumulative_micromotion_um" in fields:
        out["cumulative_micromotion_um"] = np.asarray(fields["cumulative_micromotion_um"], dtype=float)
    return out


def write_surface_fields(folder: Path, surface: str, fields: dict, info: dict, times) -> list[str]:
    """``fields_<surface>.npz``, ``fields_<surface>.xdmf`` (+ ``.h5``), the same steps as
    ``fields_<surface>.pvd`` (+ ``fields_<surface>_vtu/``) and ``fields_<surface>_cycle.xdmf`` (+ ``.h5``).

    Parameters
    ----------
    folder : the stage's output folder.
    fields : the arrays of docs/fields.md (``points_mm``, ``triangles``, ``pressure_mpa`` ...).
    info : the ``meta`` JSON of the ``.npz`` file.
    times : (F,) time value of each step for the time series: the percent of the gait cycle for a
        knee, the step number 1..F for a benchmark part.

    Returns the names of the files written.
    """
    folder = Path(folder)
    with atomic_path(folder / f"fields_{surface}.npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, meta=json.dumps(info), **fields)
    pts, cells = fields["points_mm"], {"triangle": fields["triangles"]}
    steps = [{k: np.asarray(fields[k][f]) for k in FRAME_ARRAYS if k in fields}
             for f in range(len(fields["pressure_mpa"]))]
    written = write_time_series(folder / f"fields_{surface}.xdmf", pts, cells, times, steps)
    written += write_pvd(folder / f"fields_{surface}.pvd", pts, cells, times, steps)
    agg = {"node_id": np.asarray(fields["node_ids"], dtype=np.int64), **cycle_aggregates(fields)}
    written += write_grid(folder / f"fields_{surface}_cycle.xdmf", pts, cells, agg)
    return [f"fields_{surface}.npz"] + [p.relative_to(folder).as_posix() for p in written]


#: per-node arrays of a wear-loop update record (``tkrwear_cli.wear.evolution.UpdateRecord.surfaces``)
#: and their names in the worn-insert files
_WORN_CYCLE_ARRAYS = {"node_area_mm2": "nodal_area_mm2", "node_max_pressure_mpa": "max_pressure_mpa",
                      "node_sliding_in_contact_mm": "sliding_in_contact_mm"}


def worn_point_data(records, n_points: int) -> list[dict]:
    """Point data of each worn insert of a wear loop, on all ``n_points`` nodes of the insert mesh.

    For update j (``records[j]``, the insert after it is ``worn_<j+1>``), per node, zero off the
    worn surfaces:

    * ``wear_depth_mm``, ``creep_depth_mm``: the depths of update j (mm);
    * ``cumulative_wear_depth_mm``, ``cumulative_creep_depth_mm``: summed over updates 0..j (mm);
    * ``total_depth_mm = cumulative_wear_depth_mm + cumulative_creep_depth_mm``: how far the surface
      moved in from the unworn insert (mm);
    * ``max_pressure_mpa``, ``sliding_in_contact_mm``: of the cycle simulated at the start of update
      j (on ``worn_<j>``, or the unworn insert for j = 0), the last cycle the loop simulated before
      writing this insert; on the surfaces that cycle had (the fast path: articular only);
    * ``nodal_area_mm2``: seed eq. (17) on that cycle's surface, the areas the update's volume is summed
      with: ``sum(wear_depth_mm x nodal_area_mm2)`` is the update's ``wear_volume_depth_mm3``
      (updates.csv). On the worn surface itself the areas differ by O(depth / curvature radius): +1.4 %
      in the first 0.5 Mc of the AMK fast path, where creep moves the surface by ~0.1 mm.
    """
    out = []
    cum_w, cum_c = np.zeros(n_points), np.zeros(n_points)
    for rec in records:
        d = {k: np.zeros(n_points) for k in ("wear_depth_mm", "creep_depth_mm", *_WORN_CYCLE_ARRAYS.values())}
        for r in rec.surfaces.values():
            ids = np.asarray(r["node_ids"])
            d["wear_depth_mm"][ids] += r["wear_depth_mm"]
            d["creep_depth_mm"][ids] += r["creep_depth_mm"]
            for src, name in _WORN_CYCLE_ARRAYS.items():
                if src in r:
                    d[name][ids] = r[src]
        cum_w, cum_c = cum_w + d["wear_depth_mm"], cum_c + d["creep_depth_mm"]
        d.update({"cumulative_wear_depth_mm": cum_w.copy(), "cumulative_creep_depth_mm": cum_c.copy(),
                  "total_depth_mm": cum_w + cum_c})
        out.append(d)
    return out


def write_insert_stress(folder: Path, stress: dict, surface_fields: dict) -> tuple[list[str], dict]:
    """The insert's stress fields at the chosen gait frames: ``insert_stress.xdmf`` (+ ``.h5``), a time
    series whose time is the percent of the cycle, and one single grid ``insert_stress_<pct>pct.xdmf``
    (+ ``.h5``) per frame. Returns the file names and the summary figures.

    Parameters
    ----------
    stress : ``KneeGaitResult.insert_stress``: ``points_mm``, ``tets``, ``node_ids`` and ``frames``
        ``{frame index: (percent, {von_mises_mpa, stress_mpa, equivalent_plastic_strain | None,
        displacement_mm})}`` (``tkrwear_cli.fem.knee.stress``).
    surface_fields : the cycle's surface fields (docs/fields.md) by surface: their ``pressure_mpa`` at
        the frame becomes the point field ``contact_pressure_mpa`` (0 off the contact surfaces).

    Cell data: ``von_mises_mpa``, ``stress_mpa`` (3x3, row-major), ``equivalent_plastic_strain`` (J2
    only). Point data: ``contact_pressure_mpa``, ``displacement_mm``.
    """
    folder = Path(folder)
    pts, tets, ids = stress["points_mm"], stress["tets"], np.asarray(stress["node_ids"])
    times, pdata, cdata, rows, names = [], [], [], [], []
    for i, (pct, st) in sorted(stress["frames"].items()):
        p = np.zeros(len(pts))
        for f in surface_fields.values():
            p[np.searchsorted(ids, np.asarray(f["node_ids"]))] = np.asarray(f["pressure_mpa"])[i]
        cd = {"von_mises_mpa": st["von_mises_mpa"], "stress_mpa": st["stress_mpa"]}
        if st.get("equivalent_plastic_strain") is not None:
            cd["equivalent_plastic_strain"] = st["equivalent_plastic_strain"]
        pd = {"contact_pressure_mpa": p, "displacement_mm": st["displacement_mm"]}
        name = f"insert_stress_{pct:.1f}pct.xdmf"
        names += [q.name for q in write_grid(folder / name, pts, {"tetra": tets}, pd, cd)]
        times.append(pct)
        pdata.append(pd)
        cdata.append(cd)
        eps = st.get("equivalent_plastic_strain")
        rows.append({"frame": i + 1, "percent": float(pct), "file": name,
                     "max_von_mises_mpa": float(np.max(st["von_mises_mpa"])),
                     "max_equivalent_plastic_strain": None if eps is None else float(np.max(eps)),
                     "max_contact_pressure_mpa": float(p.max())})
    if times:
        names = [q.name for q in write_time_series(folder / "insert_stress.xdmf", pts, {"tetra": tets}, times,
                                                   pdata, cdata)] + names
    return names, {"frames": rows}
