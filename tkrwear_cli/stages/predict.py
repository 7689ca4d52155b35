"""Stage ``predict``: wear law + creep + geometry updates over the simulated duration.

Reads the run's config (``wear`` section), re-solves the contact on the worn insert at
every update (``wear.update_mc``) and writes ``DIR/predict/``: ``intervals.csv`` (the
measured-data columns plus ``predicted_mm3``, see docs/data.md), ``updates.csv``, the worn
insert after each update (``worn/worn_XX.msh``, ``.stl``, ``.xdmf``), wear-depth maps and,
with ``--measured``, the error per interval, the mean and the RMS error (seed Table 12 form).
"""

from __future__ import annotations

import csv
import json
import math
import time
from pathlib import Path

import numpy as np

from tkrwear_cli.errors import TkrwearError
from tkrwear_cli.io.atomic import write_json
from tkrwear_cli.io.meshfiles import read_mesh
from tkrwear_cli.stages.common import SUMMARY, building, input_records, read_manifest, sha256, write_manifest
from tkrwear_cli.stages.mesh import CONFIG_FILE, MESH_FILE
from tkrwear_cli.stages.simulate import upstream_config, with_overrides

INTERVAL_MC = 0.5


def make_law_factory(cfg, k_by_surface: dict | None = None):
    """Surface name -> wear law of ``cfg.wear.law`` (:func:`tkrwear_cli.wear.factory.law_factory`)."""
    from tkrwear_cli.wear.factory import law_factory

    return law_factory(cfg.wear, cfg.contact, k_by_surface)


def condition_configs(run_dir: Path, cfg, overrides: list[str]) -> dict:
    """{condition: config}: 'default' is the run's config, the others apply ``cfg.conditions``."""
    out = {"default": cfg}
    for name, items in cfg.conditions.items():
        if name != "default":
            out[name] = with_overrides(cfg, list(items), f"conditions.{name}")
    return out


def _measured_means(measured_csv: Path | None) -> dict:
    if measured_csv is None:
        return {}
    from tkrwear_cli.io.measured import read_measured

    m = read_measured(measured_csv)
    out: dict = {}
    for s, c, a, b, v in zip(m.surface, m.condition, m.interval_start_mc, m.interval_end_mc, m.volume_mm3):
        out.setdefault((str(s), str(c), round(float(a), 6), round(float(b), 6)), []).append(float(v))
    return {k: (float(np.mean(v)), float(np.std(v, ddof=1)) if len(v) > 1 else 0.0, len(v)) for k, v in out.items()}


def run_predict(run_dir: Path, measured_csv: Path | None = None, overrides: list[str] | None = None,
                progress=print) -> dict:
    from tkrwear_cli.loop.predictions import make_predictions, write_predictions
    from tkrwear_cli.stages.knee import knee_fields, unworn_from_simulate
    from tkrwear_cli.stages.plots import series_plot, wear_depth_maps
    from tkrwear_cli.wear.evolution import evolve

    run_dir = Path(run_dir)
    man = read_manifest(run_dir, "mesh")
    sim_man = read_manifest(run_dir, "simulate")
    cfg = upstream_config(run_dir, overrides or [])
    if cfg.kind == "benchmark":
        raise TkrwearError(f"{run_dir}: predict needs a knee run (a design config), not a benchmark part")
    if measured_csv is not None and not Path(measured_csv).is_file():
        raise TkrwearError(f"{measured_csv}: measured-data file not found")
    k_by_surface = _identified_k(run_dir, cfg)
    t0 = time.perf_counter()
    w = cfg.wear
    n_upd = int(round(w.total_mc / w.update_mc))
    progress(f"predict: {w.law}, {n_upd} geometry updates of {w.update_mc} Mc to {w.total_mc} Mc, "
             f"creep {'on' if w.creep else 'off'}, contact by {cfg.material.name}")
    frame_rows = {}

    def on_update(rec):
        vols = ", ".join(f"{s} {r['wear_volume_depth_mm3']:.3f} mm^3" for s, r in rec.surfaces.items())
        progress(f"  update {rec.start_mc:.2f}-{rec.end_mc:.2f} Mc: {vols} ({time.perf_counter() - t0:.0f} s)")

    conditions = condition_configs(run_dir, cfg, overrides or [])
    with building(run_dir, "predict") as tmp:
        measured = _measured_means(measured_csv)
        per = int(round(INTERVAL_MC / w.update_mc))
        if per < 1 or abs(per * w.update_mc - INTERVAL_MC) > 1e-9:
            raise TkrwearError(f"wear.update_mc = {w.update_mc} must divide the {INTERVAL_MC} Mc interval")
        rows, errors, upd_rows, all_records = [], [], [], {}
        for cond, cfg_c in conditions.items():
            if len(conditions) > 1:
                progress(f"predict: condition '{cond}'")

            chain = {}  # the FE gait continues from the last geometry's state (same topology)
            cached = unworn_from_simulate(run_dir, cfg_c)

            def simulate(msh, cfg_c=cfg_c, chain=chain, cached=cached):
                if cached is not None and Path(msh) == run_dir / "mesh" / MESH_FILE:
                    chain["state"] = cached[2]
                    frame_rows["meta"] = {k: v for k, v in cached[1].items() if k != "frames"}
                    return cached[0]
                fields, frames, meta = knee_fields(cfg_c, msh, chain=chain, progress=progress, progress_every=10)
                frame_rows["meta"] = meta
                return fields

            records = evolve(run_dir / "mesh" / MESH_FILE, simulate, make_law_factory(cfg_c, k_by_surface),
                             w.update_mc, w.total_mc, tmp / "worn" / cond, creep=w.creep, progress=on_update)
            all_records[cond] = records
            surfaces = sorted(records[0].surfaces)
            upd_rows += [{"condition": cond, "surface": s, **r.row(s)} for r in records for s in surfaces]
            for s in surfaces:
                for j in range(0, len(records), per):
                    grp = records[j:j + per]
                    a, b = grp[0].start_mc, grp[-1].end_mc
                    r = [g.surfaces[s] for g in grp]
                    rows.append({
                        "surface": s, "implant": "mean", "condition": cond, "interval_start_mc": a,
                        "interval_end_mc": b, "predicted_mm3": sum(x["wear_volume_depth_mm3"] for x in r),
                        "predicted_mesh_mm3": sum(x["wear_volume_mesh_mm3"] for x in r),
                        "creep_volume_mm3": sum(x["creep_volume_mm3"] for x in r),
                        "max_wear_depth_mm": max(x["max_wear_depth_mm"] for x in r),
                        "mean_pressure_mpa": float(np.mean([x["mean_pressure_mpa"] for x in r])),
                        "mean_cross_shear": float(np.mean([x["mean_cross_shear"] for x in r])),
                        "sliding_distance_mm": float(np.mean([x["sliding_distance_mm"] for x in r]))})
        meta = frame_rows["meta"]
        records = all_records["default"]
        with open(tmp / "updates.csv", "w", newline="") as f:
            wr = csv.DictWriter(f, fieldnames=list(upd_rows[0]))
            wr.writeheader()
            wr.writerows(upd_rows)
        pred_table = make_predictions({k: [r[k] for r in rows] for k in
                                       ("surface", "implant", "condition", "interval_start_mc", "interval_end_mc",
                                        "predicted_mm3", "mean_pressure_mpa", "mean_cross_shear",
                                        "sliding_distance_mm")},
                                      comments=[f"tkrwear predict: law {w.law}, contact {cfg.material.name}, "
                                                f"update {w.update_mc} Mc; loading ISO 14243-3 approximate beyond 14 %"])
        if w.effects:
            from tkrwear_cli.loop.apply import apply_effects

            pred_table = apply_effects(w.effects, pred_table)
            for r, v in zip(rows, pred_table.predicted_mm3):
                r["model_mm3"], r["predicted_mm3"] = r["predicted_mm3"], float(v)
            progress(f"predict: applied effects {', '.join(w.effects)} from wear.effects")
        for r in rows:
            key = (r["surface"], r["condition"], round(r["interval_start_mc"], 6), round(r["interval_end_mc"], 6))
            if key in measured:
                mean, sd, n = measured[key]
                r.update({"volume_mm3": mean, "volume_sd_mm3": sd, "error_pct": 100 * (r["predicted_mm3"] - mean) / mean})
                errors.append((r["surface"], r["error_pct"]))
        write_predictions(pred_table, tmp / "intervals.csv")
        band = _band(measured_csv, pred_table, tmp, progress) if measured_csv else None
        with open(tmp / "intervals_detail.csv", "w", newline="") as f:
            keys = sorted({k for r in rows for k in r}, key=lambda k: list(rows[0]).index(k) if k in rows[0] else 99)
            wr = csv.DictWriter(f, fieldnames=keys)
            wr.writeheader()
            wr.writerows(rows)
        # wear-depth maps: cumulative wear at the end, per surface
        from tkrwear_cli.wear.geometry_update import read_tagged_msh

        base = read_tagged_msh(run_dir / "mesh" / MESH_FILE)
        plots = []
        surfaces = sorted({r["surface"] for r in rows})
        for s in surfaces:
            total = np.zeros(len(base.points))
            for rec in records:
                total[rec.surfaces[s]["node_ids"]] += rec.surfaces[s]["wear_depth_mm"]
            from tkrwear_cli.wear.evolution import SURFACE_TAGS

            tri = base.triangles(*SURFACE_TAGS[s])
            wear_depth_maps(base.points, tri, total, f"{s}: wear depth after {w.total_mc} Mc ({w.law})",
                            tmp / f"wear_depth_{s}.png")
            plots.append(f"wear_depth_{s}.png")
            sel = [r for r in rows if r["surface"] == s and r["condition"] == "default"]
            xs = [(r["interval_start_mc"] + r["interval_end_mc"]) / 2 for r in sel]
            markers = {}
            mk = [(x, r["volume_mm3"], r["volume_sd_mm3"]) for x, r in zip(xs, sel) if "volume_mm3" in r]
            if mk:
                markers["measured mean +- SD"] = tuple(np.array(v) for v in zip(*mk))
            series_plot(xs, {f"predicted ({w.law})": [r["predicted_mm3"] for r in sel]},
                        "cycles (Mc)", "interval wear volume (mm^3 per 0.5 Mc)", f"{s} interval wear", 
                        tmp / f"intervals_{s}.png", markers)
            plots.append(f"intervals_{s}.png")
        import meshio

        for rec in records:
            m = read_mesh(rec.worn_msh)
            tets = [c for c in m.cells if c.type == "tetra"]
            meshio.write(rec.worn_msh.with_suffix(".xdmf"), meshio.Mesh(m.points, tets))
        err_summary = {}
        for s in surfaces:
            e = [x for sf, x in errors if sf == s]
            if e:
                err_summary[s] = {"mean_error_pct": float(np.mean(e)), "rms_error_pct": float(math.sqrt(np.mean(np.square(e)))),
                                  "per_interval_error_pct": e}
        summary = {
            "status": "complete", "law": w.law, "law_params": _law_params(cfg, k_by_surface, surfaces),
            "contact_model": meta.get("contact_model"), "material": cfg.material.name,
            "surfaces": surfaces, "backside": meta.get("backside", "simulated"),
            "approximate_loading": bool(meta.get("approximate_loading", True)),
            "update_mc": w.update_mc, "total_mc": w.total_mc, "creep": w.creep, "effects": sorted(w.effects),
            "conditions": {c: list(cfg.conditions.get(c, [])) for c in conditions},
            "intervals": rows, "errors": err_summary, "prediction_band": band,
            "measured_target": str(measured_csv) if measured_csv else None,
            "volume_check": {s: {"depth_sum_mm3": float(sum(r.surfaces[s]["wear_volume_depth_mm3"] for r in records)),
                                 "mesh_lost_mm3": float(sum(r.surfaces[s]["wear_volume_mesh_mm3"] for r in records))}
                             for s in surfaces},
            "plots": plots, "wall_s": time.perf_counter() - t0,
        }
        write_json(tmp / SUMMARY, summary)
        inputs = input_records(run_dir, man, [MESH_FILE, CONFIG_FILE]) + input_records(run_dir, sim_man, ["summary.json"])
        if measured_csv:
            inputs.append({"path": str(measured_csv), "sha256": sha256(Path(measured_csv))})
        from tkrwear_cli.config.load import config_to_dict

        write_manifest(tmp, "predict", inputs, {**config_to_dict(cfg), "overrides": list(overrides or [])}, run_dir,
                       final_dir=run_dir / "predict")
    _print_table(rows, progress)
    progress(f"predict: {time.perf_counter() - t0:.0f} s -> {run_dir / 'predict'} (plots: {', '.join(plots)})")
    return summary


def _law_params(cfg, k_by_surface, surfaces) -> dict:
    """Per surface the law's parameters and where each came from (wear.params, run config, default)."""
    import dataclasses

    from tkrwear_cli.wear.factory import parameter_sources

    law = make_law_factory(cfg, k_by_surface)
    return {s: {"values": dataclasses.asdict(law(s).params),
                "source": parameter_sources(cfg.wear, cfg.contact, s, k_by_surface)} for s in surfaces}


def _identified_k(run_dir: Path, cfg) -> dict | None:
    """Archard's k per surface from identify-k, unless ``wear.params.archard.k_mm3_per_nm`` gives it."""
    if cfg.wear.law != "archard" or "k_mm3_per_nm" in cfg.wear.params.get("archard", {}):
        return None
    read_manifest(run_dir, "identify-k")  # refuses a missing or changed identify-k stage
    s = json.loads((run_dir / "identify-k" / SUMMARY).read_text())
    return {sf: s[f"k_{sf}_mean"] for sf in ("articular", "backside") if s.get(f"k_{sf}_mean")}


def _band(measured_csv: Path, pred_table, tmp: Path, progress) -> dict:
    """The calibrated prediction of every interval to wear.total_mc with its 90 % band: ``band.csv``."""
    from tkrwear_cli.io.measured import read_measured
    from tkrwear_cli.loop.band import calibrated_band

    band = calibrated_band(read_measured(measured_csv), pred_table)
    with open(tmp / "band.csv", "w", newline="") as f:
        wr = csv.writer(f)
        wr.writerow(["surface", "interval_start_mc", "interval_end_mc", "model_mm3", "calibrated_mm3",
                     "mean_band_lo_mm3", "mean_band_hi_mm3", "new_insert_band_lo_mm3", "new_insert_band_hi_mm3",
                     "measured_range"])
        for r in band["intervals"]:
            wr.writerow([r["surface"], r["interval_start_mc"], r["interval_end_mc"], r["model_mm3"], r["predicted_mm3"],
                         *r["mean_band_mm3"], *r["new_insert_band_mm3"], r["measured_range"]])
    for s, c in band["cumulative"].items():
        progress(f"predict: {s} calibrated (x {band['calibration']['factor'][s]:.4g}, fitted in sample to "
                 f"{measured_csv.name}) to {c['to_mc']:g} Mc: {c['predicted_mm3']:.2f} mm^3, 90 % band for a new insert "
                 f"{c['new_insert_band_mm3'][0]:.2f}-{c['new_insert_band_mm3'][1]:.2f} (band.csv; effects: `tkrwear diagnose`)")
    return band


def _print_table(rows, progress):
    progress("\nsurface    interval (Mc)  predicted mm^3  measured mm^3 (mean +- SD)  error %")
    for r in rows:
        meas = f"{r['volume_mm3']:8.3f} +- {r['volume_sd_mm3']:.3f}" if "volume_mm3" in r else "        -        "
        err = f"{r['error_pct']:+7.1f}" if "error_pct" in r else "      -"
        progress(f"{r['surface'][:4]}/{r['condition'][:9]:9s} {r['interval_start_mc']:.1f}-{r['interval_end_mc']:.1f}      "
                 f"{r['predicted_mm3']:10.3f}      {meas}          {err}")
