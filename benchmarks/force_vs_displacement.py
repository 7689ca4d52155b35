"""ISO 14243-3 (displacement control) against ISO 14243-1 (force control) on the AMK, fast path.

The AMK dovetail insert (configs/designs/amk_dovetail.toml, mesh level low), rigid-body fast path
(``material.name = "rigid_j2rb"``), CoCr mu 0.04, the same flexion and axial load (the two parts share
them), ``N_FRAMES`` frames per cycle. Per protocol, through the CLI: ``tkrwear mesh`` and ``simulate``; the
3 Mc articular wear on the unworn geometry (no geometry update, no creep) from simulate's fields with the
default laws: energy_mo with the seed's printed R_w and M (not identified on data) and Archard at the
default wear.k_start_mm3_per_nm = 2e-7 mm^3/(N m); with ``--worn`` also ``tkrwear predict`` to 3 Mc in 0.5 Mc
geometry updates with creep (energy_mo, the same defaults) for the first two cases, per interval and in
total, and its ratio (the fast path's worn-insert AP / IE solve: docs/knee_rigid.md). Reported: kinematics
ranges, peak contact pressure, the frictional-work-weighted cross-shear (seed eq. 3), the largest sliding
distance per cycle, the 3 Mc wear, the displacement/force ratio, and the AP / IE loads of the contact on
the tray. The published figure beside it (Dreyer et al. 2023, medRxiv
10.1101/2023.05.09.23289712; ../shared/notes/literature.md): 4.4 mm^3/Mc under in-vivo ("Stan")
displacement control against 1.6 mm^3/Mc under ISO force control, a ratio of 2.75; that study's
displacement input is in-vivo, not ISO 14243-3, and its implant is not the AMK: it is a side-by-side
figure, not a target. The fast path has no backside, so no backside wear or micromotion is reported.

Assumptions in every row: the AMK dimensions (docs/geometry.md); the ISO 14243-3 waveform beyond 14 %
and the whole ISO 14243-1 AP force / IE torque (docs/loading.md); the restraint presets (values recalled
from secondary literature, docs/loading.md). Writes benchmarks/out/force_vs_displacement.{csv,md} and
the kinematics plot benchmarks/out/force_vs_displacement_kinematics.png.

Deformable rows (``--deformable [N_FRAMES]``, default 12 frames; issue 19): the same two protocols (ISO 14243-3,
and ISO 14243-1 with the iso14243_1_2009 restraint) on the deformable knee gait, coarse: mesh.size_contact_mm
= 2.5, J2 insert (the default material), ``gait.max_preconditioning_cycles = 2``. Reported: the AP / IE
kinematics ranges, the backside micromotion (seed 3.3.1 points, cumulative per node), peak pressures, the
largest equilibrium residuals and the simulate wall time; with ``--predict`` also ``tkrwear predict`` over
``--total-mc`` Mc (default 1) in 0.5 Mc updates (the worn insert warm-started, AP / IE unknowns included): wear
per surface, the displacement / force ratios, and predict's cross-shear and sliding distance per surface.
Writes benchmarks/out/force_vs_displacement_deformable.{csv,md}.

Usage: ``python force_vs_displacement.py [N_FRAMES] [--worn]`` (default 24 frames), or
``python force_vs_displacement.py --deformable [N_FRAMES] [--predict] [--total-mc MC]``.
"""

from __future__ import annotations

import json
import shutil
import sys
import time

import numpy as np

from _common import OUT, ROOT, RUNS, machine_note, summary, tkrwear, write_tables

PUBLISHED = {"displacement_mm3_per_mc": 4.4, "force_mm3_per_mc": 1.6}
CASES = {
    "ISO 14243-3 (displacement)": ('"iso14243_3"', None),
    "ISO 14243-1 (force), restraint iso14243_1_2009": ('"iso14243_1"', "iso14243_1_2009"),
    "ISO 14243-1 (force), restraint iso14243_1_2009_gaps": ('"iso14243_1"', "iso14243_1_2009_gaps"),
}


FAST_SETS = ('mesh.level="low"', 'material.name="rigid_j2rb"')
FE_SETS = ("mesh.size_contact_mm=2.5", "gait.max_preconditioning_cycles=2", "wear.update_mc=0.5")


def run_case(name: str, waveform: str, restraint: str | None, n_frames: int, sets=FAST_SETS, prefix: str = "fvd_",
             predict: bool = False) -> dict:
    """mesh + simulate (+ predict with the run's wear settings) of one protocol; ``sets`` the solver's settings."""
    run = RUNS / (prefix + "".join(c if c.isalnum() else "_" for c in name)[:52 - len(prefix)])
    shutil.rmtree(run, ignore_errors=True)
    sets = [*sets, f"gait.n_frames={n_frames}", f"gait.waveform={waveform}"]
    if restraint:
        sets.append(f'gait.restraint="{restraint}"')
    args = ["mesh", ROOT / "configs/designs/amk_dovetail.toml", "--run", run]
    for s_ in sets:
        args += ["--set", s_]
    tkrwear(*args)
    t0 = time.perf_counter()
    tkrwear("simulate", "--run", run)
    out = {"run": run, "sim": summary(run), "t_sim": time.perf_counter() - t0}
    if predict:
        t0 = time.perf_counter()
        tkrwear("predict", "--run", run)
        out["pred"], out["t_pred"] = summary(run, "predict"), time.perf_counter() - t0
    return out


def figures(res: dict) -> dict:
    from tkrwear_cli.stages.knee import read_fields
    from tkrwear_cli.wear.evolution import cross_shear_mean, frozen_interval_volume_mm3
    from tkrwear_cli.wear.frames import surface_frames
    from tkrwear_cli.wear.laws import ArchardParams, make_law

    from tkrwear_cli.config.knee import KneeRunConfig
    from tkrwear_cli.wear.factory import law_factory

    run, s = res["run"], res["sim"]
    fields = read_fields(run / "simulate" / "fields_articular.npz")
    fr = surface_frames(fields)
    d = KneeRunConfig()
    v3 = frozen_interval_volume_mm3(law_factory(d.wear, d.contact)("articular"), fields, 3e6)
    archard = frozen_interval_volume_mm3(make_law("archard", ArchardParams(k_mm3_per_nm=2e-7)), fields, 3e6)
    frames = s["frames"]
    return {
        "ap_min_mm": s["ap_range_mm"][0], "ap_max_mm": s["ap_range_mm"][1],
        "ie_min_deg": s["ie_range_deg"][0], "ie_max_deg": s["ie_range_deg"][1],
        "peak_pressure_mpa": max(f["max_pressure_mpa"] for f in frames),
        "mean_pressure_mpa": float(np.mean([f["mean_pressure_mpa"] for f in frames])),
        "cross_shear": cross_shear_mean(fr),
        "max_sliding_mm_per_cycle": float(fr.slip_length_mm.sum(axis=0).max(initial=0.0)),
        "wear_3mc_energy_mo_unworn_mm3": v3, "wear_3mc_archard_unworn_mm3": archard,
        "max_abs_tray_ap_force_n": max(abs(f["tray_contact_ap_force_n"]) for f in frames),
        "max_abs_tray_ie_torque_nmm": max(abs(f["tray_contact_ie_torque_nmm"]) for f in frames),
        "frames_on_fold": s.get("frames_on_fold", 0),
        "max_ap_equivalent_error_mm": s.get("max_ap_equivalent_error_mm", 0.0),
        "max_ie_equivalent_error_deg": s.get("max_ie_equivalent_error_deg", 0.0),
        "simulate_s": res["t_sim"],
    }


def kinematics_plot(results: dict, path,
                    title: str = "AMK, rigid_j2rb fast path: ISO 14243-3 input against ISO 14243-1 solved") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for name, r in results.items():
        fr = r["sim"]["frames"]
        pct = [f["percent"] for f in fr]
        style = "k--" if "14243-3" in name else "-"
        axes[0].plot(pct, [f["ap_displacement_mm"] for f in fr], style, label=name)
        axes[1].plot(pct, [f["ie_rotation_deg"] for f in fr], style, label=name)
    for ax, lab in zip(axes, ("AP displacement (mm)", "IE rotation (deg)")):
        ax.set_xlabel("gait cycle (%) [approximate: docs/loading.md]")
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


WORN_CASES = ("ISO 14243-3 (displacement)", "ISO 14243-1 (force), restraint iso14243_1_2009")
WORN_SETS = ("wear.update_mc=0.5", "wear.total_mc=3.0")


def worn_figures(res: dict) -> dict:
    """``tkrwear predict`` to 3 Mc in 0.5 Mc geometry updates (creep on) on the case's run: volumes per interval."""
    t0 = time.perf_counter()
    args = ["predict", "--run", res["run"]]
    for s in WORN_SETS:
        args += ["--set", s]
    tkrwear(*args)
    p = summary(res["run"], "predict")
    out = {f"wear_{iv['interval_start_mc']:g}_{iv['interval_end_mc']:g}mc_energy_mo_worn_mm3": iv["predicted_mm3"]
           for iv in p["intervals"] if iv["surface"] == "articular"}
    out["wear_3mc_energy_mo_worn_mm3"] = p["totals"]["articular"]["default"]["total_mm3"]
    out["predict_worn_s"] = time.perf_counter() - t0
    return out


def main(n_frames: int, worn: bool = False) -> None:
    results = {name: run_case(name, wf, rs, n_frames) for name, (wf, rs) in CASES.items()}
    figs = {name: figures(r) for name, r in results.items()}
    if worn:
        extra = {name: worn_figures(results[name]) for name in WORN_CASES}
        blank = dict.fromkeys(extra[WORN_CASES[0]], "")
        for name in CASES:
            figs[name].update(extra.get(name, blank))
    base = figs["ISO 14243-3 (displacement)"]
    rows = []
    for key in next(iter(figs.values())):
        row = {"quantity": key}
        for name, f in figs.items():
            row[name] = f[key]
        rows.append(row)
    for name, f in figs.items():
        if "14243-1" in name:
            for law in ("wear_3mc_energy_mo_unworn_mm3", "wear_3mc_archard_unworn_mm3", "wear_3mc_energy_mo_worn_mm3"):
                if f.get(law, "") == "":
                    continue
                rows.append({"quantity": f"ratio displacement / force, {law}", **{n: "" for n in figs},
                             name: base[law] / f[law] if f[law] else float("nan")})
    pub = PUBLISHED["displacement_mm3_per_mc"] / PUBLISHED["force_mm3_per_mc"]
    rows.append({"quantity": "published ratio (Dreyer et al. 2023: 4.4 vs 1.6 mm^3/Mc; in-vivo displacement input)",
                 **{n: "" for n in figs}, "ISO 14243-3 (displacement)": pub})
    OUT.mkdir(parents=True, exist_ok=True)
    kinematics_plot(results, OUT / "force_vs_displacement_kinematics.png")
    (OUT / "force_vs_displacement_meta.json").write_text(json.dumps(
        {n: {k: r["sim"].get(k) for k in ("control", "restraint", "force_control_passes", "waveform")}
         for n, r in results.items()}, indent=1))
    write_tables("force_vs_displacement", "ISO 14243-3 against ISO 14243-1 on the AMK (rigid-body fast path)", rows, [
        machine_note(), f"AMK dovetail, mesh level low, rigid_j2rb, CoCr mu 0.04, {n_frames} frames, same flexion and "
        "axial load under both protocols",
        "wear: 3 Mc on the unworn geometry (no geometry update, no creep): energy_mo with the seed's printed R_w and M "
        "(default, not identified), Archard with k = 2e-7 mm^3/(N m) (the default wear.k_start_mm3_per_nm); a level "
        "factor cancels in the ratios" + ("; *_worn_mm3: tkrwear predict to 3 Mc in 0.5 Mc geometry updates, creep on, "
                                          "energy_mo defaults" if worn else ""),
        "cross_shear: frictional-work-weighted mean of seed eq. 3; max_sliding_mm_per_cycle: largest node sliding "
        "distance over one cycle; tray loads: contact on the tray incl. friction",
        "published: Dreyer et al. 2023 (medRxiv 10.1101/2023.05.09.23289712), 4.4 mm^3/Mc in-vivo displacement "
        "control vs 1.6 mm^3/Mc ISO force control, a different implant and input: side by side, not a target",
        "assumptions: AMK dimensions (docs/geometry.md), ISO waveforms beyond 14 % and the whole ISO 14243-1 AP "
        "force / IE torque (docs/loading.md), restraint stiffnesses and free zones (recalled, unverified: "
        "docs/loading.md); no backside (fast path)",
        "kinematics plot: benchmarks/out/force_vs_displacement_kinematics.png"])


FE_CASES = {"ISO 14243-3 (displacement), FE": ('"iso14243_3"', None),
            "ISO 14243-1 (force), FE, restraint iso14243_1_2009": ('"iso14243_1"', "iso14243_1_2009")}


def fe_figures(res: dict) -> dict:
    s = res["sim"]
    fr = s["frames"]
    row = {"ap_min_mm": s["ap_range_mm"][0], "ap_max_mm": s["ap_range_mm"][1],
           "ie_min_deg": s["ie_range_deg"][0], "ie_max_deg": s["ie_range_deg"][1],
           "peak_articular_pressure_mpa": max(f["max_pressure_articular_mpa"] for f in fr),
           "peak_backside_pressure_mpa": max(f["max_pressure_backside_mpa"] for f in fr),
           "backside_ap_micromotion_medial_um": s["ap_micromotion_medial_um"],
           "backside_ap_micromotion_lateral_um": s["ap_micromotion_lateral_um"],
           "backside_ml_micromotion_um": s["ml_micromotion_um"], "insert_ie_rotation_range_deg": s["ie_rotation_deg"],
           "cumulative_backside_max_um": s["cumulative_backside_max_um"],
           "cumulative_backside_mean_um": s["cumulative_backside_mean_um"],
           "max_abs_tray_ap_force_n": max(abs(f["tray_contact_ap_force_n"]) for f in fr),
           "max_abs_tray_ie_torque_nmm": max(abs(f["tray_contact_ie_torque_nmm"]) for f in fr),
           "max_force_residual_n": s["max_force_residual_n"], "max_moment_residual_nmm": s["max_moment_residual_nmm"],
           "max_ap_force_residual_n": s.get("max_ap_force_residual_n", ""),
           "max_ie_torque_residual_nmm": s.get("max_ie_torque_residual_nmm", ""),
           "cycles_run": s["cycles_run"], "preconditioning_converged": s["preconditioning_converged"],
           "newton_iterations_last_cycle": sum(f["newton_iterations"] for f in fr), "simulate_s": res["t_sim"]}
    if "pred" in res:
        total = res["pred"]["total_mc"]
        for surface in ("articular", "backside"):
            rows = [x for x in res["pred"]["intervals"] if x["surface"] == surface]
            row[f"predict_{total:g}mc_{surface}_mm3"] = sum(x["predicted_mm3"] for x in rows)
            row[f"{surface}_mean_cross_shear_first_interval"] = rows[0]["mean_cross_shear"]
            row[f"{surface}_sliding_distance_mm_first_interval"] = rows[0]["sliding_distance_mm"]
        row["predict_s"] = res["t_pred"]
    return row


def ratio_rows(figs: dict) -> list[dict]:
    """displacement / force ratios of the predicted wear per surface (the first case against the second)."""
    (na, a), (nb, b) = list(figs.items())[:2]
    out = []
    for key in a:
        if key.startswith("predict_") and key.endswith("_mm3") and isinstance(a[key], float) and \
                isinstance(b.get(key), float) and b[key]:
            out.append({"quantity": f"ratio displacement / force, {key}", na: "", nb: a[key] / b[key]})
    return out


def main_deformable(n_frames: int, predict: bool, total_mc: float = 1.0) -> None:
    import subprocess

    results, failed = {}, {}
    for name, (wf, rs) in FE_CASES.items():
        try:
            results[name] = run_case(name, wf, rs, n_frames, (*FE_SETS, f"wear.total_mc={total_mc}"), "fvd_fe_",
                                     predict)
        except subprocess.CalledProcessError as err:  # a stage stopped (e.g. a frame did not converge): say so
            failed[name] = f"failed: {' '.join(map(str, err.cmd[1:3]))} (see its summary.json)"
    figs = {name: fe_figures(r) for name, r in results.items()}
    if not figs:
        raise SystemExit(f"no deformable case completed: {failed}")
    for name, msg in failed.items():
        figs[name] = {k: (msg if i == 0 else "") for i, k in enumerate(next(iter(figs.values())))}
    rows = [{"quantity": key, **{name: f.get(key, "") for name, f in figs.items()}} for key in next(iter(figs.values()))]
    if not failed:
        rows += ratio_rows(figs)
    OUT.mkdir(parents=True, exist_ok=True)
    kinematics_plot(results, OUT / "force_vs_displacement_deformable_kinematics.png",
                    "AMK, deformable J2 insert (coarse): ISO 14243-3 input against ISO 14243-1 solved")
    write_tables("force_vs_displacement_deformable", "ISO 14243-3 against ISO 14243-1 on the AMK (deformable gait, coarse)",
                 rows, [machine_note(), f"AMK dovetail, mesh.size_contact_mm 2.5, J2 insert, CoCr mu 0.04 (articular and "
                 f"backside), {n_frames} frames, gait.max_preconditioning_cycles 2, same flexion and axial load",
                 "backside micromotion: range over the last cycle at the seed 3.3.1 points; cumulative: sliding summed "
                 "over frames in contact (docs/knee_gait.md)",
                 "force control: AP and IE of the femur solved per frame with the applied AP force / IE torque, the "
                 "restraint and the contact (friction included); restraint values assumed (docs/loading.md)",
                 f"predict (if run): {total_mc:g} Mc in updates of 0.5 Mc, creep on, default wear laws (energy_mo with "
                 "the seed's printed parameters, not identified or calibrated: a level factor cancels in the ratios); "
                 "cross-shear and sliding distance: predict's first interval (unworn insert)",
                 "kinematics plot: benchmarks/out/force_vs_displacement_deformable_kinematics.png"])


if __name__ == "__main__":
    if "--deformable" in sys.argv:
        from _common import option

        argv = sys.argv[1:]
        total = float(option(argv, "--total-mc", "1.0"))
        nums = [a for a in argv if a.isdigit()]
        main_deformable(int(nums[0]) if nums else 12, "--predict" in argv, total)
    else:
        nums = [a for a in sys.argv[1:] if a.isdigit()]
        main(int(nums[0]) if nums else 24, "--worn" in sys.argv)
