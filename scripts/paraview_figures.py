"""Render the two figures of docs/paraview.md from the project's own XDMF files (matplotlib; no pvpython).

    python scripts/paraview_figures.py --worn RUN/predict/worn/default/worn_06.xdmf \
        --backside RUN2/simulate/fields_backside_cycle.xdmf --out docs/img

The files are read back with ``meshio.read`` exactly as ParaView or a user script would read them
(docs/fields.md): the worn insert's tetrahedra with the point field ``cumulative_wear_depth_mm``,
and the backside surface with ``cumulative_micromotion_um``. Writes ``worn_insert_wear_depth.png``
and ``backside_cumulative_micromotion.png`` into ``--out`` and prints their paths.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

_TET_FACES = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]])  #: face j is opposite vertex j


def boundary_faces(points: np.ndarray, tets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Faces on exactly one tetrahedron (the outer surface), wound outward, and their unit normals."""
    faces = tets[:, _TET_FACES].reshape(-1, 3)
    opposite = tets.reshape(-1)  # vertex j of tet e opposite face 4e + j
    _, idx, count = np.unique(np.sort(faces, axis=1), axis=0, return_index=True, return_counts=True)
    keep = idx[count == 1]
    f, opp = faces[keep].copy(), opposite[keep]
    n = np.cross(points[f[:, 1]] - points[f[:, 0]], points[f[:, 2]] - points[f[:, 0]])
    inward = np.einsum("ij,ij->i", n, points[opp] - points[f[:, 0]]) > 0
    f[inward] = f[inward][:, [0, 2, 1]]
    n[inward] *= -1
    return f, n / np.linalg.norm(n, axis=1, keepdims=True)


def worn_figure(path: Path, out: Path, field: str = "cumulative_wear_depth_mm") -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import meshio
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    m = meshio.read(path)
    tets = np.concatenate([c.data for c in m.cells if c.type == "tetra"])
    x = m.points
    faces, normals = boundary_faces(x, tets)
    depth_um = 1000.0 * np.asarray(m.point_data[field])
    face_val = depth_um[faces].mean(axis=1)
    top = normals[:, 2] > 0.2  # faces looking up: the articular surface and the rim's top
    fig = plt.figure(figsize=(11, 4.8))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    norm = plt.Normalize(0.0, max(float(depth_um.max()), 1e-12))
    cmap = plt.get_cmap("magma")
    pc = Poly3DCollection(x[faces[top]], facecolors=cmap(norm(face_val[top])), edgecolor="none")
    ax.add_collection3d(pc)
    for i, lim in enumerate((ax.set_xlim, ax.set_ylim, ax.set_zlim)):
        lim(x[:, i].min(), x[:, i].max())
    ax.set_box_aspect(np.ptp(x, axis=0))
    ax.view_init(elev=38, azim=-60)
    ax.set_xlabel("x (mm, + medial)")
    ax.set_ylabel("y (mm, + anterior)")
    ax.set_zlabel("z (mm)")
    ax.set_title("worn insert, upper faces", fontsize=9)
    ax2 = fig.add_subplot(1, 2, 2)
    upward = faces[top]
    t = ax2.tripcolor(x[:, 0], x[:, 1], upward, depth_um, shading="gouraud", cmap=cmap, norm=norm)
    ax2.set_aspect("equal")
    ax2.set_xlabel("x (mm, + medial)")
    ax2.set_ylabel("y (mm, + anterior)")
    ax2.set_title("seen from above", fontsize=9)
    fig.colorbar(t, ax=[ax, ax2], label=f"{field.removesuffix('_mm')} (um)", shrink=0.8)
    fig.suptitle(f"{path.name}: point data '{field}' (max {depth_um.max():.1f} um)", fontsize=10)
    dst = out / "worn_insert_wear_depth.png"
    fig.savefig(dst, dpi=110)
    plt.close(fig)
    return dst


def backside_figure(path: Path, out: Path, field: str = "cumulative_micromotion_um") -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import meshio

    m = meshio.read(path)
    tri = np.concatenate([c.data for c in m.cells if c.type == "triangle"])
    v = np.asarray(m.point_data[field])
    fig, ax = plt.subplots(figsize=(7, 4.8))
    t = ax.tripcolor(m.points[:, 0], m.points[:, 1], tri, v, shading="gouraud", cmap="viridis")
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm, + medial)")
    ax.set_ylabel("y (mm, + anterior)")
    fig.colorbar(t, ax=ax, label=f"{field} (um)", shrink=0.8)
    ax.set_title(f"{path.name}: point data '{field}', backside seen from above\n"
                 f"(max {v.max():.1f} um, area-weighted mean "
                 f"{np.average(v, weights=m.point_data['nodal_area_mm2']):.1f} um)", fontsize=9)
    fig.tight_layout()
    dst = out / "backside_cumulative_micromotion.png"
    fig.savefig(dst, dpi=110)
    plt.close(fig)
    return dst


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worn", type=Path, required=True, help="a predict/worn/<condition>/worn_NN.xdmf")
    ap.add_argument("--backside", type=Path, required=True, help="a simulate/fields_backside_cycle.xdmf")
    ap.add_argument("--out", type=Path, default=Path("docs/img"))
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    print(worn_figure(a.worn, a.out))
    print(backside_figure(a.backside, a.out))


if __name__ == "__main__":
    main()
