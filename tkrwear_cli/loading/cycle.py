"""The gait cycle a knee run is driven by: one builder for the mesh preview and both solvers.

``gait_cycle(gait)`` reads the run config's ``[gait]`` section (duck-typed): the built-in
``gait.waveform`` (ISO 14243-3 displacement control or ISO 14243-1 force control) or the user's
``gait.csv_path`` (read with the channels of that waveform's control mode and resampled to
``gait.n_frames``), then the test-condition factors ``gait.axial_force_scale``,
``gait.ie_rotation_scale`` and ``gait.ap_displacement_scale``. Under force control the IE and AP
factors have no channel to act on and are refused; ``gait_restraint(gait)`` gives the soft-tissue
restraint preset ``gait.restraint`` of a force-controlled gait, and a non-default ``gait.restraint``
under displacement control (where no spring acts) is refused.
"""

from __future__ import annotations

from tkrwear_cli.errors import TkrwearError
from tkrwear_cli.loading.csvio import read_waveform_csv
from tkrwear_cli.loading.iso14243 import DEFAULT_RESTRAINT_NAME, RESTRAINTS, WAVEFORMS, SoftTissueRestraint
from tkrwear_cli.loading.waveform import Waveform, resample, scaled

#: control mode of each built-in waveform (the CSV of ``gait.csv_path`` is read with its channels)
CONTROL_OF = {"iso14243_3": "displacement", "iso14243_1": "force"}


def gait_cycle(gait, n_frames: int | None = None) -> Waveform:
    """The scaled gait cycle of ``gait`` sampled at ``n_frames`` (default ``gait.n_frames``) frames."""
    n = int(gait.n_frames if n_frames is None else n_frames)
    control = CONTROL_OF[gait.waveform]
    wf = resample(read_waveform_csv(gait.csv_path, kind=control), n) if gait.csv_path else WAVEFORMS[gait.waveform](n)
    factors = {"axial_force_n": gait.axial_force_scale}
    if control == "displacement":
        factors.update(ie_rotation_deg=gait.ie_rotation_scale, ap_displacement_mm=gait.ap_displacement_scale)
        name = getattr(gait, "restraint", DEFAULT_RESTRAINT_NAME)
        if name != DEFAULT_RESTRAINT_NAME:
            raise TkrwearError(f"gait.restraint = {name!r}: {gait.waveform} is displacement controlled, no soft-tissue "
                               f"restraint acts; expected the default {DEFAULT_RESTRAINT_NAME!r} (or gait.waveform = "
                               f"'iso14243_1')")
    else:
        for key in ("ie_rotation_scale", "ap_displacement_scale"):
            if getattr(gait, key) != 1.0:
                raise TkrwearError(f"gait.{key} = {getattr(gait, key)!r}: {gait.waveform} is force controlled, "
                                   f"there is no {key.split('_')[0].upper()} displacement channel to scale; expected 1")
    return scaled(wf, factors)


def gait_restraint(gait) -> SoftTissueRestraint:
    """The soft-tissue restraint preset ``gait.restraint`` (force control; values assumed, docs/loading.md)."""
    return RESTRAINTS[getattr(gait, "restraint", DEFAULT_RESTRAINT_NAME)]


def control_of(gait) -> str:
    """``'displacement'`` or ``'force'``: the control mode of ``gait.waveform`` (and of its CSV)."""
    return CONTROL_OF[gait.waveform]


def is_scaled(gait) -> bool:
    return any(getattr(gait, k) != 1.0 for k in ("axial_force_scale", "ie_rotation_scale", "ap_displacement_scale"))
