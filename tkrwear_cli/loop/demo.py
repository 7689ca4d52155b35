"""Diagnose demo on the AMK knee-simulator data with a steady stand-in prediction.

The base prediction is constant per surface, the mean over all intervals and implants of
the measured data (:func:`tkrwear_cli.loop.predictions.steady_predictions`): a stand-in
until ``predict`` writes real predictions. Run ``python -m tkrwear_cli.loop.demo [out]``.
"""

from __future__ import annotations

import sys
from pathlib import Path

from tkrwear_cli.io.measured import read_measured
from tkrwear_cli.loop.diagnose import run_diagnose
from tkrwear_cli.loop.report import write_report
from tkrwear_cli.loop.predictions import steady_predictions

DATA = Path(__file__).resolve().parents[2] / "data" / "knee_simulator_amk_interval_wear.csv"


def run_amk_demo(out: str | Path, data: str | Path = DATA) -> dict:
    """Run :func:`run_diagnose` on the AMK data against the steady base; write the report to ``out``."""
    measured = read_measured(data)
    result = run_diagnose(measured, steady_predictions(measured))
    write_report(result, out)
    return result


if __name__ == "__main__":
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("runs/diagnose_demo")
    res = run_amk_demo(out)
    print(f"error before: RMS {res['error_before']['rms_pct']:.1f} %, after: RMS {res['error_after']['rms_pct']:.1f} %; "
          f"selected: {', '.join(s['name'] for s in res['selected_effects']) or 'none'}; report in {out}")
