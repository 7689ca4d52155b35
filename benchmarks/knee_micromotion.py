"""Backside micromotion of the AMK against the knee simulator (seed 3.3, Table 9), and its lock-clearance sensitivity.

For each case (material, tray finish, pin clearance, rail clearance) the deformable knee gait
(docs/knee_gait.md) runs the ISO 14243-3 cycle with preconditioning (5 % rule) and reports the
last cycle's maximum AP micromotion per condyle, ML and IE ranges, cumulative backside
micromotion, iterations and time. The measured row is McNulty et al. as the seed prints it
(data/backside_micromotion_amk.csv: 510 +- 275 um medial, 345 +- 190 um lateral, polished CoCr);
the thesis's own model rows are printed beside, for comparison only.

Assumptions, in every row: the AMK dimensions (docs/geometry.md), the ISO waveform beyond 14 %
of the cycle (docs/loading.md), and the lock clearances, which no source gives for the AMK: the
sweep shows what clearance the measured micromotion would imply; it is not a measurement.

Friction law (``--law``, a column of the table): ``regularised`` (the default law, writes
knee_micromotion.{csv,md,png}) or ``exact_stick`` (the return map with its Uzawa loop, the
settings of :data:`LAWS`; writes knee_micromotion_exact_stick.{csv,md,png} and
knee_micromotion_law_change.md, the change of every row against knee_micromotion.csv).

Resume: the rows already in the law's CSV with the same case key (:data:`KEY`: material, tray, pin,
rail, femur ML, mesh size, law) are read back instead of rerun, and the tables are rewritten
(atomically: temporary file and rename) after every case, so a killed run loses at most the row it
was on. The last cycle's AP series of each row (the right panel of the plot) goes to
``<name>_series.json`` beside the CSV; a row read back without one is left out of that panel.
``--cases 7,9-13`` runs only those indices of :data:`CASES` (the table keeps every row it has);
``--rerun`` runs the selected cases even if the CSV has them, replacing their rows.

Usage: ``python knee_micromotion.py [SIZE_CONTACT_MM] [--law regularised|exact_stick] [--cases I,J-K] [--rerun]``
(default 2.5 mm; the seed's mesh is 0.889 mm).
"""

from __future__ import annotations

import csv
import json
import sys
import time

from _common import OUT, ROOT, RUNS, atomic_write_text, machine_note, option, typed_value, write_tables

from tkrwear_cli.config.knee import FINISH_LAWS

#: the friction laws of ``--law``: the contact settings each one adds (benchmarks/out/knee_friction_law.md)
LAWS = {"regularised": {"friction_law": "regularised"},
        #: contact.friction_law unset: the tray finish's settings (config/knee.py FINISH_LAWS)
        "default": {},
        "exact_stick": {"friction_law": "return_map", "tangential_stiffness_factor": 0.1, "uzawa_iterations": 10,
                        "uzawa_tol_mm": 1e-4, "uzawa_update": "in_newton", "uzawa_surfaces": "tray"},
        #: exact stick on the tray only, the condyles regularised: the grit-blasted tray's default settings, run
        #: on either tray (the reference of the polished tray's candidates below)
        "tray_exact_stick": dict(FINISH_LAWS["ti_grit_blasted"]),
        #: candidates for the polished tray's default (issue 16; knee_friction_law_cocr.py screens them at pin 0)
        "tray_uzawa_1um": {"friction_law": "return_map", "articular_friction_law": "regularised",
                           "tangential_stiffness_factor": 0.03, "uzawa_iterations": 10, "uzawa_tol_mm": 1e-3,
                           "uzawa_update": "in_newton", "uzawa_surfaces": "tray"},
        "tray_plain_kt0.1": {"friction_law": "return_map", "articular_friction_law": "regularised",
                             "tangential_stiffness_factor": 0.1},
        "tray_plain_kt0.05": {"friction_law": "return_map", "articular_friction_law": "regularised",
                              "tangential_stiffness_factor": 0.05}}
#: the last cycle's headline figures of a knee benchmark row: column -> ``CycleSummary`` attribute
CYCLE_FIGURES = {"ap_max_medial_um": "ap_max_medial_um", "ap_max_lateral_um": "ap_max_lateral_um",
                 "ml_range_um": "ml_range_um", "ie_range_deg": "ie_range_deg",
                 "cumulative_peak_um": "peak_cumulative_um", "cumulative_mean_um": "mean_cumulative_um"}
#: the figures compared row by row between the laws (knee_micromotion_law_change.md)
COMPARED = (*CYCLE_FIGURES, "newton_iterations", "wall_s")

#: the columns that identify a row of the table (a row with the same values is not rerun)
KEY = ("material", "tray", "pin_clearance_mm", "rail_clearance_mm", "femur_ml", "size_contact_mm", "friction_law")
#: the text columns of the table; the other columns are read back as numbers
TEXT = ("source", "friction_law", "design", "material", "tray", "femur_ml")
#: the integer columns of the table
INTEGER = ("cycles", "newton_iterations", "dofs")

#: (material, tray finish, pin clearance mm, rail clearance mm[, femur ML: free (default) | fixed])
CASES = [
    ("j2", "cocr_polished", 0.0, 0.0),
    ("j2", "cocr_polished", 0.1, 0.0),
    ("j2", "cocr_polished", 0.2, 0.0),
    ("j2", "cocr_polished", 0.3, 0.0),
    ("j2", "cocr_polished", 0.4, 0.0),
    ("j2", "ti_grit_blasted", 0.0, 0.0),
    ("linear_elastic", "cocr_polished", 0.0, 0.0),
    ("linear_elastic", "cocr_polished", 0.2, 0.0),
    ("viscoelastic", "cocr_polished", 0.0, 0.0),
    ("viscoelastic", "cocr_polished", 0.2, 0.0),
    ("j2", "cocr_polished", 0.2, 0.1),
    ("j2", "cocr_polished", 0.2, 0.2),
    ("j2", "cocr_polished", 0.0, 0.0, "fixed"),
    ("j2", "cocr_polished", 0.2, 0.0, "fixed"),
]



def cycle_figures(c, columns=tuple(CYCLE_FIGURES)) -> dict:
    """The columns ``columns`` of :data:`CYCLE_FIGURES` from the ``CycleSummary`` ``c`` (um, deg)."""
    return {k: getattr(c, CYCLE_FIGURES[k]) for k in columns}


def solve_case(material, finish, pin_c, rail_c, femur_ml="free", *, size_mm, design="amk_dovetail", lock=None,
               law="regularised", gait=None, contact=None):
    """Mesh (cached under ``runs/bench``) and run the knee gait of one case.

    ``gait`` adds settings to the gait section (e.g. ``{"n_frames": 24}``); ``contact``, if given, replaces the
    contact settings of ``LAWS[law]`` (the tray finish stays ``finish``). Returns ``(cfg, result, wall_s,
    cpu_s)``: the run configuration, the ``KneeGaitResult``, and the wall and process CPU time of the gait run
    (s; the mesh build is not counted). Raises the run's ``ConvergenceError`` if it did not converge.
    """
    import dolfinx_solver  # noqa: F401

    from tkrwear_cli.config.design import load_design
    from tkrwear_cli.config.knee import KneeRunConfig
    from tkrwear_cli.fem.knee import run_knee_gait
    from tkrwear_cli.geometry.knee import build_insert

    d = load_design(ROOT / f"configs/designs/{design}.toml").model_dump()
    d["mesh"]["size_contact_mm"] = size_mm
    if d["lock"]["kind"] == "dovetail":
        d["lock"]["pin_clearance_mm"], d["lock"]["rail_clearance_mm"] = pin_c, rail_c
    d["lock"].update(lock or {})
    cfg = KneeRunConfig.model_validate({**d, "material": {"name": material},
                                        "contact": {"tray_finish": finish,
                                                    **(LAWS[law] if contact is None else contact)},
                                        "gait": {"femur_ml": femur_ml, **(gait or {})}})
    tag = "_".join(f"{k}{v}" for k, v in sorted((lock or {}).items()))
    msh = RUNS / f"micromotion_{design}_h{size_mm}_pin{pin_c}_rail{rail_c}{tag}.msh"
    msh.parent.mkdir(parents=True, exist_ok=True)
    if not msh.is_file():
        build_insert(cfg, msh)
    t0, c0 = time.perf_counter(), time.process_time()
    res = run_knee_gait(cfg, msh)
    wall_s, cpu_s = time.perf_counter() - t0, time.process_time() - c0
    if res.error is not None:
        raise res.error
    return cfg, res, wall_s, cpu_s


def run_case(material, finish, pin_c, rail_c, femur_ml="free", *, size_mm, design="amk_dovetail", lock=None,
             law="regularised", contact=None):
    """One table row of :func:`solve_case` (``law`` names the row's friction law; ``contact`` as there)."""
    cfg, res, wall_s, _ = solve_case(material, finish, pin_c, rail_c, femur_ml, size_mm=size_mm, design=design,
                                     lock=lock, law=law, contact=contact)
    c = res.cycles[-1]
    last = [r for r in res.records if r.cycle == c.cycle]
    tx = [r.ml_translation_mm for r in last]
    return {"source": "tkrwear", "friction_law": law, "design": design, "size_contact_mm": size_mm,
            "interference_mm": cfg.lock.interference_mm, "material": material, "tray": finish, "femur_ml": femur_ml, "pin_clearance_mm": pin_c,
            "rail_clearance_mm": rail_c, **cycle_figures(c),
            "femur_ml_travel_mm": max(tx) - min(tx), "cycles": len(res.cycles),
            "newton_iterations": sum(r.newton_iterations for r in res.records),
            "max_force_residual_n": max(abs(r.force_residual_n) for r in res.records),
            "max_ml_force_residual_n": max(abs(r.ml_force_residual_n) for r in res.records),
            "dofs": res.dofs, "wall_s": wall_s,
            "series_medial_um": [r.ap_micromotion_medial_um for r in last],
            "series_lateral_um": [r.ap_micromotion_lateral_um for r in last],
            "percent": [r.percent for r in last]}


def measured_rows():
    rows = []
    with open(ROOT / "data" / "backside_micromotion_amk.csv") as f:
        for r in csv.DictReader(line for line in f if not line.startswith("#")):
            rows.append(r)
    return rows


def plot(rows, meas, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cocr = [r for r in rows if r["tray"] == "cocr_polished"]
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    ax = axes[0]
    m = next(r for r in meas if r["kind"] == "measured")
    for side, col, off in (("medial", "C0", -0.15), ("lateral", "C1", 0.15)):
        mu, sd = float(m[f"ap_{side}_um"]), float(m[f"ap_{side}_spread_um"])
        ax.axhspan(mu - sd, mu + sd, color=col, alpha=0.12)
        ax.axhline(mu, color=col, lw=0.8, ls="--")
        for mat, mk in (("j2", "o"), ("linear_elastic", "s"), ("viscoelastic", "^")):
            sel = [r for r in cocr if r["material"] == mat and r["rail_clearance_mm"] == 0.0 and r["femur_ml"] == "free"]
            ax.plot([r["pin_clearance_mm"] + off * 0.1 for r in sel], [r[f"ap_max_{side}_um"] for r in sel], mk + "-",
                    color=col, label=f"{side}, {mat}")
    ax.set_xlabel("pin clearance (mm, radial) [assumption: not published for the AMK]")
    ax.set_ylabel("max AP micromotion (um)")
    ax.set_title("AMK, polished CoCr: model vs knee simulator (band: McNulty mean +- spread)", fontsize=9)
    ax.legend(fontsize=7, ncol=2)
    ax.grid(alpha=0.3)
    ax = axes[1]
    for r in rows:
        if r["material"] == "j2" and r["femur_ml"] == "free" and r["pin_clearance_mm"] in (0.0, 0.2) and \
                r["rail_clearance_mm"] == 0.0 and "percent" in r:
            avg = [(a + b) / 2 for a, b in zip(r["series_medial_um"], r["series_lateral_um"])]
            ax.plot(r["percent"], avg, label=f"{r['tray']}, pin clearance {r['pin_clearance_mm']} mm")
    if not ax.lines:
        ax.text(0.5, 0.5, "no stored series for these rows\n(read back from a CSV written before\n"
                "the _series.json sidecar; rerun them to plot)", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("gait cycle (%) [ISO 14243-3, approximate beyond 14 %]")
    ax.set_ylabel("average AP micromotion of the condyles (um)")
    ax.set_title("J2: average AP micromotion over the cycle (DiSilvestro Ti: about 0-70 um)", fontsize=9)
    if ax.lines:
        ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def law_change(rows, law, against="regularised"):
    """Rows of the change of :data:`COMPARED` from the CSV of law ``against`` (knee_micromotion.csv: regularised)
    to ``rows`` (``law``), case by case."""
    with open(OUT / f"{table_name(against)}.csv") as f:
        old = [r for r in csv.DictReader(line for line in f if not line.startswith("#")) if r["source"] == "tkrwear"]
    key = ("material", "tray", "femur_ml", "pin_clearance_mm", "rail_clearance_mm")
    out = []
    for r in rows:
        o = next((o for o in old if all(str(o[k]) == str(r[k]) or _num(o[k]) == _num(r[k]) for k in key)), None)
        if o is None:
            continue
        row = {k: r[k] for k in key}
        for q in COMPARED:
            a, b = float(o[q]), float(r[q])
            row[f"{q}_{against}"], row[f"{q}_{law}"] = a, b
            row[f"{q}_change_percent"] = 100 * (b - a) / a if a else float("nan")
        out.append(row)
    return out


def _num(v):
    try:
        return float(v)
    except (TypeError, ValueError):
        return v


def table_name(law: str) -> str:
    """The file stem of the tables of ``law`` in ``benchmarks/out``."""
    return "knee_micromotion" if law == "regularised" else f"knee_micromotion_{law}"


def settings_note(law: str) -> str:
    """The contact settings of ``law`` as the tables state them."""
    if LAWS[law]:
        return str(LAWS[law])
    return f"the defaults: contact.friction_law unset, the tray finish's settings {FINISH_LAWS}"


def change_name(law: str, against: str) -> str:
    """The file stem of the table of ``law``'s change against ``against`` (exact stick against the regularised
    law keeps its first name)."""
    if (law, against) == ("exact_stick", "regularised"):
        return "knee_micromotion_law_change"
    return f"knee_micromotion_{law}_vs_{against}"


def case_key(row: dict) -> tuple:
    """The :data:`KEY` values of a row (numbers as floats), what decides that two rows are the same case."""
    return tuple(float(row[k]) if k in ("pin_clearance_mm", "rail_clearance_mm", "size_contact_mm") else str(row[k])
                 for k in KEY)


def read_rows(law: str) -> list[dict]:
    """The model rows of the law's CSV (``[]`` if there is none), typed as :func:`run_case` returns them, with
    their series from ``<name>_series.json`` where it has them. Every row needs its ``size_contact_mm``."""
    path = OUT / f"{table_name(law)}.csv"
    if not path.is_file():
        return []
    lines = path.read_text().splitlines()
    rows = []
    for r in csv.DictReader(ln for ln in lines if not ln.startswith("#")):
        if r["source"] != "tkrwear":
            continue
        if not r.get("size_contact_mm"):
            raise SystemExit(f"{path}: field size_contact_mm: expected the row's mesh size (mm), got none")
        rows.append({k: typed_value(k, v, TEXT, INTEGER) for k, v in r.items()})
    series_path = path.with_name(f"{table_name(law)}_series.json")
    series = json.loads(series_path.read_text()) if series_path.is_file() else {}
    for r in rows:
        r.update(series.get(json.dumps(case_key(r)), {}))
    return rows


def select_cases(spec: str | None) -> list[int]:
    """The :data:`CASES` indices of ``--cases`` (``"7,9-13"``; all of them if ``spec`` is None)."""
    if spec is None:
        return list(range(len(CASES)))
    out = []
    for part in spec.split(","):
        a, _, b = part.partition("-")
        out += range(int(a), int(b or a) + 1)
    bad = [i for i in out if not 0 <= i < len(CASES)]
    if bad:
        raise SystemExit(f"--cases {spec!r}: indices {bad} not in 0..{len(CASES) - 1}")
    return out


def _key_of_case(c: tuple, size_mm: float, law: str) -> tuple:
    """The :func:`case_key` of the :data:`CASES` entry ``c`` run at ``size_mm`` with ``law``."""
    return case_key(dict(zip(("material", "tray", "pin_clearance_mm", "rail_clearance_mm", "femur_ml"),
                             (*c[:4], c[4] if len(c) > 4 else "free")), size_contact_mm=size_mm, friction_law=law))


def _ordered(rows: list[dict], size_mm: float, law: str) -> list[dict]:
    """``rows`` in the order of :data:`CASES` (rows of no case last, in the order they came)."""
    index = {_key_of_case(c, size_mm, law): i for i, c in enumerate(CASES)}
    return sorted(rows, key=lambda r: index.get(case_key(r), len(CASES)))


def main(size_mm: float, law: str = "regularised", cases: list[int] | None = None, rerun: bool = False):
    """Run the cases ``cases`` (indices of :data:`CASES`; all by default) not yet in the law's CSV at
    ``size_mm`` (with ``rerun``: also those that are, replacing their rows) and rewrite the tables after
    each one."""
    rows = read_rows(law)
    other = sorted({r["size_contact_mm"] for r in rows} - {size_mm})
    if other:
        raise SystemExit(f"{table_name(law)}.csv holds rows at size_contact_mm {other}, not {size_mm}: the tables "
                         "keep one mesh size; move that file away to start a table at this size")
    for i in (range(len(CASES)) if cases is None else cases):
        c = CASES[i]
        key = _key_of_case(c, size_mm, law)
        if not rerun and any(case_key(r) == key for r in rows):
            print(f"case {i} {c}: in {table_name(law)}.csv, read back", flush=True)
            continue
        print(f"case {i} {c}: running", flush=True)
        new = run_case(*c, size_mm=size_mm, law=law)
        rows = [r for r in rows if case_key(r) != key] + [new]
        write(_ordered(rows, size_mm, law), size_mm, law)  # after every case: a run cut short keeps its rows
    if rows:
        write(_ordered(rows, size_mm, law), size_mm, law)


def write(rows, size_mm: float, law: str):
    meas = measured_rows()
    table = [{k: v for k, v in r.items() if not k.startswith("series") and k != "percent"} for r in rows]
    for m in meas:
        row = {k: "" for k in table[0]}
        row.update({"source": m["source"], "material": m["kind"], "tray": "cocr_polished",
                    "ap_max_medial_um": m["ap_medial_um"] + (f" +- {m['ap_medial_spread_um']}" if m["ap_medial_spread_um"] else ""),
                    "ap_max_lateral_um": m["ap_lateral_um"] + (f" +- {m['ap_lateral_spread_um']}" if m["ap_lateral_spread_um"] else ""),
                    "ml_range_um": m["ml_um"], "ie_range_deg": m["ie_deg"]})
        table.append(row)
    OUT.mkdir(parents=True, exist_ok=True)
    name = table_name(law)
    series = {json.dumps(case_key(r)): {k: r[k] for k in ("series_medial_um", "series_lateral_um", "percent")}
              for r in rows if "percent" in r}
    atomic_write_text(OUT / f"{name}_series.json", json.dumps(series))
    tmp_png = OUT / f".{name}.tmp.png"
    plot(rows, meas, tmp_png)
    tmp_png.replace(OUT / f"{name}.png")
    comments = [machine_note(), f"mesh size_contact_mm = {size_mm} (P1, {rows[0]['dofs']} DOFs)",
                "assumptions: AMK dimensions (docs/geometry.md), ISO 14243-3 beyond 14 % (docs/loading.md), "
                "lock clearances (not published for the AMK: a sweep, not a measurement)",
                "measured: McNulty et al. via the seed (magnitude +- spread as printed); thesis rows: its Table 9, "
                "for comparison only", f"plot: {name}.png",
                f"friction law {law!r}: contact settings {settings_note(law)}"]
    write_tables(name, f"Backside micromotion of the AMK (seed 3.3), friction law {law}", table, comments)
    # every law against the regularised one and both exact-stick variants (those it is not, whose table exists)
    for against in ("regularised", "exact_stick", "tray_exact_stick"):
        if against == law or not (OUT / f"{table_name(against)}.csv").is_file():
            continue
        write_tables(change_name(law, against), f"Backside micromotion: {law} against {against}",
                     law_change(rows, law, against),
                     [machine_note(), f"mesh size_contact_mm = {size_mm}",
                      f"{against}: {table_name(against)}.csv (contact settings {settings_note(against)}); "
                      f"{law}: {name}.csv (contact settings {settings_note(law)})",
                      f"change_percent = 100 ({law} - {against}) / {against}; wall_s on a shared 2-core machine "
                      "(noisy: compare newton_iterations)"])


if __name__ == "__main__":
    argv = sys.argv[1:]
    law = option(argv, "--law", "regularised")
    if law not in LAWS:
        raise SystemExit(f"--law {law!r}: expected one of {', '.join(LAWS)}")
    picked = select_cases(option(argv, "--cases", None))
    rerun = "--rerun" in argv
    if rerun:
        argv.remove("--rerun")
    main(float(argv[0]) if argv else 2.5, law, picked, rerun)
