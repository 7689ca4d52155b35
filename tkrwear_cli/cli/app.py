"""The ``tkrwear`` command: thin typer wrappers around the stages (no physics here)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Optional

import typer

from tkrwear_cli.errors import TkrwearError

app = typer.Typer(add_completion=False, pretty_exceptions_enable=False, no_args_is_help=True, help=(
    "tkrwear: finite-element prediction of articular and backside UHMWPE wear of modular total "
    "knee replacements. Stages share one run directory: mesh -> simulate -> identify-k -> predict."))

RUN = typer.Option(..., "--run", help="run directory shared by the stages")
SET = typer.Option(None, "--set", help="override a config value: section.key=value (repeatable)")


@app.command()
def mesh(config: Path = typer.Argument(..., help="run configuration (TOML)"), run: Path = RUN,
         set_: Optional[list[str]] = SET):
    """Validate CONFIG and build the part mesh into RUN/mesh/ (msh, XDMF, summary, manifest)."""
    from tkrwear_cli.stages.mesh import run_mesh

    run_mesh(config, run, set_ or [])


@app.command()
def simulate(run: Path = RUN, set_: Optional[list[str]] = SET):
    """Solve the contact problem per load step; write RUN/simulate/ (fields, summary, manifest).

    Runs in parallel under `mpirun -n N tkrwear simulate --run DIR`. Overrides may change
    the material, contact, loading and solver sections, not the mesh.
    """
    from tkrwear_cli.stages.simulate import run_simulate

    run_simulate(run, set_ or [])


@app.command("identify-k")
def identify_k(run: Path = RUN,
               measured: Path = typer.Option(..., "--measured", help="measured interval wear (docs/data.md)"),
               implant: str = typer.Option("all", "--implant", help="N, mean or all"),
               jobs: Optional[int] = typer.Option(None, "--jobs", help="worker processes for the implants "
                                                  "(default: one per available core)"),
               set_: Optional[list[str]] = SET):
    """Archard factors k_A, k_B per implant and interval, iterated with the geometry update (seed Fig. 20)."""
    from tkrwear_cli.stages.identify_k import run_identify_k

    run_identify_k(run, measured, implant, set_ or [], jobs=jobs)


@app.command()
def predict(run: Path = RUN,
            measured: Optional[Path] = typer.Option(None, "--measured", help="compare with measured intervals"),
            set_: Optional[list[str]] = SET):
    """Wear (wear.law, default energy_mo) and creep with geometry updates; predicted interval volumes."""
    from tkrwear_cli.stages.predict import run_predict

    run_predict(run, measured, set_ or [])


@app.command()
def diagnose(run: Path = RUN,
             measured: Path = typer.Option(..., "--measured", help="measured-data CSV (docs/data.md)"),
             effect: Optional[list[str]] = typer.Option(None, "--effect", help="restrict the candidate effects"),
             suggest: str = typer.Option("simulate", "--suggest", help="next-test ranking when candidates are "
                                         "ambiguous: simulate (IE x2, load x0.6, AP x1.5 on the run's model, plus "
                                         "measurement and duration), measurement (no simulation) or none"),
             n_boot: int = typer.Option(200, "--n-boot", min=20, help="implant bootstrap replicates of the band")):
    """Close the loop: calibrate, select effects by out-of-sample skill, predict with a band.

    Writes RUN/diagnose/ (summary.json with calibration, out_of_sample, candidates,
    selected_effects, ambiguous, prediction, next_test, next_steps; report.md; plots;
    effects.toml for `predict`).
    """
    from tkrwear_cli.stages.diagnose import run_diagnose_stage

    run_diagnose_stage(run, measured, effect, suggest=suggest, n_boot=n_boot)


@app.command()
def synth(run: Path = RUN, out: Path = typer.Option(..., "--out", help="CSV to write"),
          effect: Optional[str] = typer.Option(None, "--effect", help="truth form (see docs/diagnose.md); none: no effect"),
          param: Optional[list[str]] = typer.Option(None, "--param", help="truth parameter name=value (repeatable)"),
          seed: int = typer.Option(0, help="noise seed"),
          noise: float = typer.Option(0.15, help="relative SD of the interval noise"),
          implants: int = typer.Option(6, help="number of simulated implants"),
          measurement: str = typer.Option("gravimetric", help="gravimetric | dimensional | alternate")):
    """Make a measured-data file from RUN/predict with an effect the file does not declare."""
    from tkrwear_cli.config.load import parse_override
    from tkrwear_cli.stages.diagnose import run_synth

    params = {parse_override(f"p.{p}")[0][-1]: parse_override(f"p.{p}")[1] for p in (param or [])}
    run_synth(run, out, effect, params, seed, noise, implants, measurement)


@app.command()
def calibrate(run: Path = RUN,
              measured: Optional[Path] = typer.Option(None, "--measured", help="knee-simulator intervals (docs/data.md)"),
              pin_on_disk: Optional[Path] = typer.Option(None, "--pin-on-disk", help="pin-on-disk volumes CSV "
                                                         "(docs/calibrate.md; needs a '# source:' line)"),
              law: str = typer.Option("energy_mo", "--law", help="energy_mo (r_w_mm, m_mc_n_per_mm) or kang (eq. 5)"),
              set_: Optional[list[str]] = SET):
    """Fit energy_mo r_w_mm and m_mc_n_per_mm (or Kang's coefficients) to MEASURED or PIN-ON-DISK data.

    Writes RUN/calibrate/ (params.toml with a wear.params.<law> table, fit.csv, summary.json,
    manifest.json). --measured needs RUN/simulate; see docs/calibrate.md.
    """
    from tkrwear_cli.stages.calibrate import run_calibrate

    run_calibrate(run, measured, pin_on_disk, set_ or [], law=law)


def main() -> None:
    """Entry point: user errors become one line on stderr and exit status 2."""
    try:
        app(prog_name="tkrwear")
    except TkrwearError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
