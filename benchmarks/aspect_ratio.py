"""Rectangular-path pin-on-disk wear against aspect ratio: energy_mo with and without the texture factor.

Steady per-cycle volume of the energy_mo law (the law itself, through
``steady_volume_per_cycle_mm3``) on A x B rectangles of 20 mm perimeter (Turell's paths:
A + B = 10 mm), 150 N on a 50 mm^2 pin (3 MPa), the default M, for alpha = 0 (the seed's
eqs. 11-16 alone) and the default alpha = 0.4358 (fitted to Turell's peak at 0.3, docs/wear.md);
beside them Turell's model k ~ A/(A+B) (eq. 4), each normalised to its own peak. Turell's
measured per-path volumes were not retrievable; only the location of their peak (0.3) is
marked.

Writes benchmarks/out/aspect_ratio.{csv,md,png}. Usage: ``python aspect_ratio.py``.
"""

from __future__ import annotations

import numpy as np
from _common import OUT, machine_note, write_tables

from tkrwear_cli.wear.laws import (DEFAULT_ISOTROPIC_TOUGHENING, TURELL_PEAK_ASPECT_RATIO, EnergyMOLaw,
                                   EnergyMOParams, TurellLaw, TurellParams)
from tkrwear_cli.wear.pin_on_disk import PinOnDiskPath, steady_volume_per_cycle_mm3

RATIOS = np.round(np.arange(0.025, 0.5001, 0.025), 3)
HALF_PERIMETER_MM = 10.0


def volumes(law) -> np.ndarray:
    return np.array([steady_volume_per_cycle_mm3(law, PinOnDiskPath("rectangular", HALF_PERIMETER_MM * r,
                                                                    HALF_PERIMETER_MM * (1 - r), load_n=150.0,
                                                                    pin_area_mm2=50.0, n_steps=8).frames())
                     for r in RATIOS])


def main():
    laws = {"energy_mo, alpha 0 (seed)": EnergyMOLaw(EnergyMOParams(isotropic_toughening=0.0)),
            f"energy_mo, alpha {DEFAULT_ISOTROPIC_TOUGHENING} (default)": EnergyMOLaw(EnergyMOParams()),
            "Turell A/(A+B) (eq. 4)": TurellLaw(TurellParams(1e-6))}
    vol = {name: volumes(law) for name, law in laws.items()}
    rows = [{"aspect_ratio": float(r), **{f"{name} [mm^3/Mc]": float(v[i] * 1e6) for name, v in vol.items()}}
            for i, r in enumerate(RATIOS)]
    peaks = {name: float(RATIOS[int(np.argmax(v))]) for name, v in vol.items()}

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    for name, v in vol.items():
        ax.plot(RATIOS, v / v.max(), "o-", ms=3, label=f"{name}: peak at {peaks[name]:.3f}")
    ax.axvline(TURELL_PEAK_ASPECT_RATIO, color="k", ls="--", lw=0.8, label="Turell's measured peak (3 x 7 mm)")
    ax.set_xlabel("aspect ratio A / (A + B), A + B = 10 mm")
    ax.set_ylabel("steady wear per cycle / its peak")
    ax.set_title("Rectangular pin-on-disk paths, 3 MPa, default M", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    OUT.mkdir(parents=True, exist_ok=True)
    fig.savefig(OUT / "aspect_ratio.png", dpi=110)
    plt.close(fig)
    comments = [machine_note(), "energy_mo steady per-cycle volume on flat pins (8 frames per rectangle), 150 N on "
                "50 mm^2, mu 0.04, default R_w and M; Turell scaled by 1e-6 mm^3/(N m)",
                "peaks: " + "; ".join(f"{k} {v:.3f}" for k, v in peaks.items()),
                "Turell's measured per-path volumes not retrievable: only their peak location (0.3) is used",
                "plot: aspect_ratio.png"]
    write_tables("aspect_ratio", "Rectangular-path wear against aspect ratio", rows, comments)


if __name__ == "__main__":
    main()
