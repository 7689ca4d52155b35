"""Mesh convergence of the P1 knee gait (issue 16): what P1 penalty contact costs in accuracy at each mesh size.

The deformable knee gait (docs/knee_gait.md; J2 insert, amk_dovetail design with pin and rail clearance 0,
the shipped default contact law ``regularised``, polished CoCr tray, femur ML free) runs the ISO 14243-3 cycle
at a sequence of contact mesh sizes ``h = mesh.size_contact_mm``, every row with the same gait: :data:`GAIT`
(24 frames per cycle, 2 cycles; the figures are the last cycle's). Each row is one :func:`knee_micromotion.solve_case`
call, so the mesh and the run are those of ``benchmarks/knee_micromotion.py``.

Per row: h, the mesh level of ``tkrwear_cli.config.design.MESH_LEVEL_SIZE_MM`` it equals (if any), DOFs, the
penalty stiffness ``k_n = contact.penalty_stiffness_factor x E / h`` (N/mm^3: it grows as h falls, so the limit
h -> 0 is also the exact-contact limit), frames, cycles, Newton iterations, wall and process CPU time of the gait
run, and the figures of :data:`FIGURES`. The wear integrals are computed from the last cycle's nodal fields
(docs/fields.md) as the wear stage reads them (``tkrwear_cli.wear.frames.surface_frames``):

- Archard sum per cycle, seed eq. (10)'s denominator: ``W = sum_f sum_i p_fi S_fi NA_i`` (N mm per cycle;
  p in MPa, S the slip increment in mm, NA the nodal area of seed eq. 17 in mm^2);
- energy_mo per-cycle volume: the default wear law with the run config's wear section (seed parameters, MM = 1
  articular / ``wear.mode_mechanism_backside`` backside) at its periodic state,
  ``tkrwear_cli.wear.pin_on_disk.steady_volume_per_cycle_mm3`` (mm^3 per cycle).

Convergence (the .md): for each figure its change between consecutive sizes, and from the three finest sizes
``h1 > h2 > h3`` the observed order p and the extrapolated value f0 of ``f(h) = f0 + C h^p`` (:func:`richardson`;
the sizes need not have a constant ratio), with each size's error ``f(h) - f0``. Where the two differences have
opposite signs the sequence is not monotone and no extrapolation is given; where they grow the order is negative
and none is given either.

Resume: rows already in ``benchmarks/out/knee_mesh_convergence.csv`` (same size, frames and cycles) are read back,
the tables are rewritten (atomically) after every row, so a killed run loses at most the row it was on. The
last cycle's fields of every row go to ``runs/bench/knee_mesh_convergence_h<h>/fields_*.npz``.

Usage: ``python knee_mesh_convergence.py [--sizes 2.5,1.8,1.3,0.889] [--max-row-s 1500] [--tables-only]``. Sizes
run coarsest first; after a row slower than ``--max-row-s`` (wall s) the finer sizes are not started. A size
outside :data:`SIZES_MM` (e.g. ``--sizes 1.397``, level low) is a row beside the sequence. ``--tables-only``
rewrites the tables from the CSV without running.
"""

from __future__ import annotations

import json
import math
import os
import sys

from _common import OUT, RUNS, atomic_write_text, machine_note, option, read_typed_csv, write_tables
from knee_micromotion import cycle_figures, solve_case

NAME = "knee_mesh_convergence"
#: the default sizes (mm): the lock height (2.5 mm, the coarsest the design accepts) down to level medium
SIZES_MM = (2.5, 1.8, 1.3, 0.889)
#: the gait settings of every row
GAIT = {"n_frames": 24, "max_preconditioning_cycles": 2}
#: (column, label) of the figures whose convergence the .md analyses
FIGURES = (
    ("ap_max_medial_um", "AP micromotion medial (um)"),
    ("ap_max_lateral_um", "AP micromotion lateral (um)"),
    ("ml_range_um", "ML micromotion (um)"),
    ("ie_range_deg", "IE micromotion (deg)"),
    ("cumulative_peak_um", "cumulative backside micromotion peak (um)"),
    ("cumulative_mean_um", "cumulative backside micromotion mean (um)"),
    ("peak_pressure_articular_mpa", "peak articular pressure (MPa)"),
    ("peak_pressure_backside_mpa", "peak backside pressure (MPa)"),
    ("articular_area_peak_load_mm2", "articular contact area at the peak-load frame (mm^2)"),
    ("archard_articular_nmm", "Archard sum p S NA, articular (N mm / cycle)"),
    ("archard_backside_nmm", "Archard sum p S NA, backside (N mm / cycle)"),
    ("energy_mo_articular_mm3", "energy_mo volume, articular (mm^3 / cycle)"),
    ("energy_mo_backside_mm3", "energy_mo volume, backside (mm^3 / cycle)"),
)
TEXT = ("mesh_level",)
INTEGER = ("dofs", "n_frames", "cycles", "newton_iterations", "newton_iterations_last_cycle")


def mesh_level(size_mm: float) -> str:
    """The name of the mesh level whose contact size is ``size_mm`` (``""`` if none)."""
    from tkrwear_cli.config.design import MESH_LEVEL_SIZE_MM

    return next((k for k, v in MESH_LEVEL_SIZE_MM.items() if abs(v - size_mm) < 1e-9), "")


def wear_integrals(cfg, fields: dict) -> dict:
    """Per-cycle wear integrals of the last cycle's fields (module docstring), by surface.

    ``archard_<surface>_nmm = sum_f sum_i p_fi S_fi NA_i`` (N mm / cycle) and ``energy_mo_<surface>_mm3``, the
    energy_mo law's periodic per-cycle volume ``sum_i depth_i NA_i`` (mm^3 / cycle).
    """
    from tkrwear_cli.wear.factory import law_factory
    from tkrwear_cli.wear.frames import surface_frames
    from tkrwear_cli.wear.pin_on_disk import steady_volume_per_cycle_mm3

    wear = cfg.wear.model_copy(update={"law": "energy_mo", "params": {}})
    laws = law_factory(wear, cfg.contact)
    out = {}
    for surf in ("articular", "backside"):
        sf = surface_frames(fields[surf])
        out[f"archard_{surf}_nmm"] = float((sf.ps_mpa_mm() * sf.nodal_area_mm2[None, :]).sum())
        out[f"energy_mo_{surf}_mm3"] = steady_volume_per_cycle_mm3(laws(surf), sf)
    return out


def peak_load_area_mm2(fields: dict) -> float:
    """Articular contact area at the last cycle's frame of largest axial load: ``sum_i NA_i [p_i > 0]`` (mm^2)."""
    import numpy as np

    art = fields["articular"]
    f = int(np.argmax(art["step_load_n"]))
    return float(art["nodal_area_mm2"][art["pressure_mpa"][f] > 0].sum())


def run_row(size_mm: float) -> dict:
    """Run the gait at ``size_mm`` and return its row (module docstring)."""
    from tkrwear_cli.fem.knee.records import save_fields

    load0 = os.getloadavg()[0]
    cfg, res, wall_s, cpu_s = solve_case("j2", "cocr_polished", 0.0, 0.0, "free", size_mm=size_mm, gait=GAIT)
    out_dir = RUNS / f"{NAME}_h{size_mm}"
    save_fields(res, out_dir, cfg)
    atomic_write_text(out_dir / "records.json", json.dumps([r.summary() for r in res.records]))
    c = res.cycles[-1]
    last = [r for r in res.records if r.cycle == c.cycle]
    row = {"size_contact_mm": size_mm, "mesh_level": mesh_level(size_mm), "dofs": res.dofs,
           "k_n_n_per_mm3": res.k_n, "n_frames": len(last), "cycles": len(res.cycles),
           "newton_iterations": sum(r.newton_iterations for r in res.records),
           "newton_iterations_last_cycle": c.newton_iterations, "wall_s": wall_s, "cpu_s": cpu_s,
           "load_1min_at_start": load0, **cycle_figures(c),
           "peak_pressure_articular_mpa": max(r.max_pressure_articular_mpa for r in last),
           "peak_pressure_backside_mpa": max(r.max_pressure_backside_mpa for r in last),
           "articular_area_peak_load_mm2": peak_load_area_mm2(res.fields)}
    row.update(wear_integrals(cfg, res.fields))
    return row


def richardson(h: list[float], f: list[float]) -> dict:
    """Observed order and extrapolated value of three sizes ``h1 > h2 > h3`` and their figures ``f``.

    Model ``f(h) = f0 + C h^p``: p solves ``(h1^p - h2^p) / (h2^p - h3^p) = (f1 - f2) / (f2 - f3)`` (bisection on
    0.05 <= p <= 10; the left side increases with p), then ``C = (f2 - f3) / (h2^p - h3^p)``, ``f0 = f3 - C h3^p``.
    Returns ``{"status", "order", "f0"}``; status is ``"monotone"`` (order and f0 given), ``"not monotone"``
    (the differences change sign), ``"no change"``, ``"differences do not shrink (p < 0.05)"`` or ``"p > 10"``.
    """
    (h1, h2, h3), (f1, f2, f3) = h, f
    d1, d2 = f1 - f2, f2 - f3
    if d1 == 0 and d2 == 0:
        return {"status": "no change", "order": math.nan, "f0": f3}
    if d1 * d2 <= 0:
        return {"status": "not monotone", "order": math.nan, "f0": math.nan}
    ratio = d1 / d2

    def g(p):
        return (h1 ** p - h2 ** p) / (h2 ** p - h3 ** p) - ratio

    lo, hi = 0.05, 10.0
    if g(lo) > 0:
        return {"status": "differences do not shrink (p < 0.05)", "order": math.nan, "f0": math.nan}
    if g(hi) < 0:
        return {"status": "p > 10", "order": math.nan, "f0": math.nan}
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if g(mid) < 0 else (lo, mid)
    p = 0.5 * (lo + hi)
    C = d2 / (h2 ** p - h3 ** p)
    return {"status": "monotone", "order": p, "f0": f3 - C * h3 ** p}


#: observed orders accepted as asymptotic: P1 converges at most as h^2 (displacement, L2) and as h (stress, pressure);
#: a fitted p beyond P_MAX means the differences fell faster than P1 can converge (a coincidence of mesh noise)
P_MIN, P_MAX = 0.5, 2.5


def _pct(a: float, b: float) -> str:
    return f"{100 * (b - a) / a:+.2f} %" if a else "n/a"


def convergence_md(rows: list[dict]) -> str:
    """The .md sections of the changes between sizes and the extrapolation of each figure (module docstring).

    The analysis uses the rows at :data:`SIZES_MM`; other rows (e.g. a mesh level beside the sequence) are
    compared with the sequence row nearest in h, as a measure of the mesh-to-mesh scatter.
    """
    rows = sorted(rows, key=lambda r: -r["size_contact_mm"])
    seq = [r for r in rows if r["size_contact_mm"] in SIZES_MM]
    off = [r for r in rows if r["size_contact_mm"] not in SIZES_MM]
    hs = [r["size_contact_mm"] for r in seq]
    out = ["\n## Change between sizes\n",
           "Change of each figure from the size before (coarser) to this one, percent of the coarser value.\n",
           "| figure | " + " | ".join(f"h {h:g}" for h in hs) + " |", "|---|" + "---|" * len(hs)]
    for k, label in FIGURES:
        cells = ["-"] + [_pct(a[k], b[k]) for a, b in zip(seq, seq[1:])]
        out.append(f"| {label} | " + " | ".join(cells) + " |")
    if off:
        out += ["\n## Rows beside the sequence (mesh-to-mesh scatter)\n",
                "Change of each figure from the sequence row nearest in h to this row (percent of the sequence "
                "row): a size change of a few percent, so any change well beyond the trend between sequence rows "
                "is the scatter of the unstructured mesh (node positions at the measuring points, facets of the "
                "contact patch), not convergence.\n"]
        near = [min(seq, key=lambda s: abs(math.log(s["size_contact_mm"] / r["size_contact_mm"]))) for r in off]
        out += ["| figure | " + " | ".join(f"h {n['size_contact_mm']:g} -> {r['size_contact_mm']:g}"
                                           for r, n in zip(off, near)) + " |", "|---|" + "---|" * len(off)]
        for k, label in FIGURES:
            out.append(f"| {label} | " + " | ".join(_pct(n[k], r[k]) for r, n in zip(off, near)) + " |")
    if len(seq) < 3:
        out.append("\n(fewer than three sizes in the sequence: no observed order)\n")
        return "\n".join(out) + "\n"
    tri = seq[-3:]
    out += [f"\n## Extrapolation h -> 0 (three finest sizes: {', '.join(f'{r['size_contact_mm']:g}' for r in tri)} mm)\n",
            "f(h) = f0 + C h^p fitted through the three finest sizes (`richardson`): p is the observed order, f0 "
            "an extrapolation (not a measurement); error = 100 (f(h) - f0) / f0 at every size, given where the "
            f"sequence is monotone. Status `asymptotic`: {P_MIN} <= p <= {P_MAX}. Status `not asymptotic`: P1 "
            "converges at most as h^2 for displacements and h for pressures, so a fitted p beyond that (or below "
            f"{P_MIN}) is a coincidence of mesh scatter and its f0 and errors are not credible. "
            + ("Check order: p from the three coarsest sizes. " if len(seq) > 3 else "")
            + "Where the sequence is not monotone nothing is extrapolated and the finest change is the only error "
            f"indicator. Spread: (max - min) / finest value over every row with h <= {tri[0]['size_contact_mm']:g} mm "
            "(rows beside the sequence included), the band within which mesh scatter leaves the figure.\n"]
    cols = ["figure", "status", "order p", *(["order p (coarsest three)"] if len(seq) > 3 else []),
            "f0 (extrapolated)", *[f"error h {h:g}" for h in hs], "finest change", f"spread h <= {tri[0]['size_contact_mm']:g}"]
    out += ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for k, label in FIGURES:
        rich = richardson([r["size_contact_mm"] for r in tri], [r[k] for r in tri])
        mono = rich["status"] == "monotone" and rich["f0"]
        status = ("asymptotic" if P_MIN <= rich["order"] <= P_MAX else "not asymptotic") if mono else rich["status"]
        cells = [label, status, f"{rich['order']:.2f}" if rich["status"] == "monotone" else "-"]
        if len(seq) > 3:
            chk = richardson([r["size_contact_mm"] for r in seq[:3]], [r[k] for r in seq[:3]])
            cells.append(f"{chk['order']:.2f}" if chk["status"] == "monotone" else chk["status"])
        if mono:
            f0 = rich["f0"]
            cells += [f"{f0:.4g}"] + [f"{100 * (r[k] - f0) / f0:+.2f} %" for r in seq]
        else:
            cells += ["-"] * (1 + len(seq))
        cells.append(_pct(tri[1][k], tri[2][k]))
        band = [r[k] for r in rows if r["size_contact_mm"] <= tri[0]["size_contact_mm"]]
        cells.append(f"{100 * (max(band) - min(band)) / abs(tri[2][k]):.2f} %" if tri[2][k] else "n/a")
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out) + "\n"


def plot(rows: list[dict], path) -> None:
    """Each figure of :data:`FIGURES` against h (log h axis, finest right): the :data:`SIZES_MM` sequence as a
    line, other rows as crosses, the extrapolated f0 dashed (dotted where the order is not asymptotic)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    seq = sorted((r for r in rows if r["size_contact_mm"] in SIZES_MM), key=lambda r: -r["size_contact_mm"])
    off = [r for r in rows if r["size_contact_mm"] not in SIZES_MM]
    n = len(FIGURES)
    ncol = 4
    fig, axes = plt.subplots(math.ceil(n / ncol), ncol, figsize=(16, 3.2 * math.ceil(n / ncol)))
    hs = [r["size_contact_mm"] for r in seq]
    for ax, (k, label) in zip(axes.flat, FIGURES):
        ax.plot(hs, [r[k] for r in seq], "o-")
        if off:
            ax.plot([r["size_contact_mm"] for r in off], [r[k] for r in off], "x", color="C2", label="beside the sequence")
        if len(seq) >= 3:
            rich = richardson(hs[-3:], [r[k] for r in seq[-3:]])
            if rich["status"] == "monotone":
                fit = P_MIN <= rich["order"] <= P_MAX
                ax.axhline(rich["f0"], color="C1" if fit else "C3", ls="--" if fit else ":", lw=0.8,
                           label=f"f0 (extrapolated), p = {rich['order']:.2f}" + ("" if fit else ", not asymptotic"))
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
        ax.set_xscale("log")
        ticks = sorted(hs)  # the sequence's sizes (rows beside it lie too close to label)
        ax.set_xticks(ticks, [f"{h:g}" for h in ticks], fontsize=7)
        ax.minorticks_off()
        ax.invert_xaxis()
        ax.set_xlabel("size_contact_mm h (mm)")
        ax.set_title(label, fontsize=8)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def read_rows() -> list[dict]:
    """The rows of ``OUT/knee_mesh_convergence.csv`` (``[]`` if none), typed."""
    return read_typed_csv(OUT / f"{NAME}.csv", TEXT, INTEGER)


def write(rows: list[dict]) -> None:
    """The CSV, the .md (table and convergence sections) and the PNG, all atomically."""
    rows = sorted(rows, key=lambda r: -r["size_contact_mm"])
    comments = [machine_note(), "AMK dovetail (pin / rail clearance 0), J2, polished CoCr (mu 0.04), regularised "
                "friction law (contact.friction_law = 'regularised'), femur ML free, P1 with vertex quadrature on the contact facets",
                f"gait: ISO 14243-3 (approximate beyond 14 %), {GAIT['n_frames']} frames, "
                f"{GAIT['max_preconditioning_cycles']} cycles; figures of the last cycle",
                "k_n = 30 E / h: the penalty stiffens as h falls (h -> 0 is also the exact-contact limit)",
                "archard_*: sum_f sum_i p S NA per cycle (N mm); energy_mo_*: the default wear law's periodic "
                "per-cycle volume (seed parameters; backside MM 0.05) from the same fields",
                "articular_area_peak_load_mm2: sum of NA where p > 0 at the frame of largest axial load",
                "wall_s / cpu_s: the gait run (mesh build excluded), one FE process at a time on the shared machine",
                f"plot: {NAME}.png; command: cd benchmarks && python {NAME}.py"]
    md = write_tables(NAME, "Knee gait: P1 mesh convergence (issue 16)", rows, comments)
    atomic_write_text(OUT / f"{NAME}.md", md + convergence_md(rows))
    tmp = OUT / f".{NAME}.tmp.png"
    plot(rows, tmp)
    tmp.replace(OUT / f"{NAME}.png")


def main(sizes: list[float], max_row_s: float) -> None:
    """Run the sizes not yet in the CSV (coarsest first), rewriting the tables after each row."""
    rows = read_rows()
    for h in sorted(sizes, reverse=True):
        old = [r for r in rows if r["size_contact_mm"] == h and r["n_frames"] == GAIT["n_frames"]
               and r["cycles"] == GAIT["max_preconditioning_cycles"]]
        if old:
            print(f"h {h}: in {NAME}.csv, read back", flush=True)
            row = old[0]
        else:
            print(f"h {h}: running", flush=True)
            row = run_row(h)
            rows = [r for r in rows if r["size_contact_mm"] != h] + [row]
            write(rows)
        if row["wall_s"] > max_row_s:
            print(f"h {h}: {row['wall_s']:.0f} s > --max-row-s {max_row_s:.0f}: finer sizes not started", flush=True)
            break
    if rows:
        write(rows)


if __name__ == "__main__":
    argv = sys.argv[1:]
    tables_only = "--tables-only" in argv
    if tables_only:
        argv.remove("--tables-only")
    sizes = [float(s) for s in option(argv, "--sizes", ",".join(map(str, SIZES_MM))).split(",")]
    main([] if tables_only else sizes, float(option(argv, "--max-row-s", "1500")))
