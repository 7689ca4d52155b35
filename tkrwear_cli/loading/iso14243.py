"""ISO 14243-3 (displacement control) and ISO 14243-1 (force control) gait cycles, and the
ISO 14243-1 soft-tissue restraint.

Only the first 15 % of the ISO 14243-3 table is public as numbers
(``data/iso14243_3_first_15pct.csv``, points at 0..14 %). Each built-in waveform is the periodic
shape-preserving cubic Hermite curve (:func:`~tkrwear_cli.loading.waveform.periodic_curve`)
through those public points plus the labelled control points of :data:`CONTROL_POINTS_3` and
:data:`CONTROL_POINTS_1`. Everything beyond 14 % (and all of the ISO 14243-1 AP force and IE
torque) is **approximate**; docs/loading.md gives the basis of every control point.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable, NamedTuple

import numpy as np

from tkrwear_cli.errors import TkrwearError
from tkrwear_cli.loading.csvio import PERCENT_COLUMN, read_table
from tkrwear_cli.loading.waveform import DISPLACEMENT_CHANNELS, FORCE_CHANNELS, Waveform, periodic_curve

PUBLIC_POINTS_CSV = Path(__file__).resolve().parents[2] / "data" / "iso14243_3_first_15pct.csv"
PUBLIC_LAST_PERCENT = 14.0


class ControlPoint(NamedTuple):
    """One assumed point of a built-in waveform beyond the public data.

    ``value`` is in the unit of ``channel``; ``feature`` says what the point represents and
    ``basis`` why it is placed there (every entry is an assumption, see docs/loading.md).
    """

    channel: str
    percent: float
    value: float
    feature: str
    basis: str


_EXTREMA = "published extremum (ISO 14243-3 range as commonly quoted; data/iso14243_3_first_15pct.csv header)"
_SHAPE = "assumption: typical level-walking shape, not a published number"

# ISO 14243-3, beyond the public 0..14 % points. Units: deg, N, mm, deg.
CONTROL_POINTS_3: tuple[ControlPoint, ...] = (
    ControlPoint("flexion_deg", 16.0, 16.0, "stance flexion peak", _SHAPE + "; public points flatten at 15.8 deg by 14 %"),
    ControlPoint("flexion_deg", 28.0, 10.0, "extension during mid-stance", _SHAPE),
    ControlPoint("flexion_deg", 40.0, 5.0, "mid/terminal-stance extension minimum", _SHAPE),
    ControlPoint("flexion_deg", 50.0, 9.0, "pre-swing flexion onset", _SHAPE),
    ControlPoint("flexion_deg", 60.0, 35.0, "flexion at toe-off", _SHAPE),
    ControlPoint("flexion_deg", 70.0, 58.0, "swing flexion peak", _EXTREMA + "; peak time near 70 % (brief, ISO figure)"),
    ControlPoint("flexion_deg", 80.0, 47.0, "swing extension", _SHAPE),
    ControlPoint("flexion_deg", 90.0, 17.0, "terminal swing extension", _SHAPE),
    ControlPoint("flexion_deg", 96.0, 2.5, "full extension before heel strike", _SHAPE + "; closes on the public 0 deg at 0 %"),
    ControlPoint("axial_force_n", 20.0, 2000.0, "unloading after the first peak", _SHAPE),
    ControlPoint("axial_force_n", 30.0, 1250.0, "mid-stance force minimum between the two peaks", _SHAPE),
    ControlPoint("axial_force_n", 38.0, 1700.0, "rise to the second peak", _SHAPE),
    ControlPoint("axial_force_n", 45.0, 2200.0, "second (push-off) stance peak", _SHAPE + "; below the 2600 N first peak"),
    ControlPoint("axial_force_n", 52.0, 1400.0, "unloading before toe-off", _SHAPE),
    ControlPoint("axial_force_n", 58.0, 400.0, "unloading before toe-off", _SHAPE),
    ControlPoint("axial_force_n", 62.0, 167.6, "swing-phase minimum force (held to 100 %)", _EXTREMA + "; equals the public 0 % value"),
    ControlPoint("ap_displacement_mm", 25.0, -5.0, "posterior translation continuing", _SHAPE + "; public slope -0.17 mm/% at 14 %"),
    ControlPoint("ap_displacement_mm", 35.0, -5.2, "maximum posterior displacement", _EXTREMA + "; time assumed"),
    ControlPoint("ap_displacement_mm", 45.0, -4.6, "anterior return", _SHAPE),
    ControlPoint("ap_displacement_mm", 55.0, -2.5, "anterior return", _SHAPE),
    ControlPoint("ap_displacement_mm", 62.0, -0.6, "anterior return", _SHAPE),
    ControlPoint("ap_displacement_mm", 68.0, 0.0, "neutral through swing (held to 100 %)", _EXTREMA + "; equals the public 0 % value"),
    ControlPoint("ie_rotation_deg", 18.0, 1.5, "internal rotation continuing", _SHAPE + "; public slope +0.07 deg/% at 14 %"),
    ControlPoint("ie_rotation_deg", 28.0, 1.9, "maximum (positive) rotation", _EXTREMA + "; time assumed"),
    ControlPoint("ie_rotation_deg", 40.0, 0.5, "reversal", _SHAPE),
    ControlPoint("ie_rotation_deg", 50.0, -2.5, "reversal", _SHAPE),
    ControlPoint("ie_rotation_deg", 58.0, -5.7, "minimum (negative) rotation near toe-off", _EXTREMA + "; time assumed"),
    ControlPoint("ie_rotation_deg", 70.0, -4.5, "return during swing", _SHAPE),
    ControlPoint("ie_rotation_deg", 80.0, -2.5, "return during swing", _SHAPE),
    ControlPoint("ie_rotation_deg", 90.0, -1.5, "return to the heel-strike value", _SHAPE + "; closes on the public -1.57 deg at 0 %"),
)

_SHAPE_1 = (
    "assumption: shape and extrema recalled from secondary literature on ISO 14243-1, not verified; "
    "no public numbers found"
)

# ISO 14243-1 AP force (N) and IE torque (N mm) over the whole cycle; flexion and axial force are
# those of ISO 14243-3 (the two parts share them).
CONTROL_POINTS_1: tuple[ControlPoint, ...] = (
    ControlPoint("ap_force_n", 0.0, 0.0, "no AP force at heel strike", _SHAPE_1),
    ControlPoint("ap_force_n", 4.0, -60.0, "early posterior force", _SHAPE_1),
    ControlPoint("ap_force_n", 12.0, 110.0, "anterior force peak in loading response", _SHAPE_1),
    ControlPoint("ap_force_n", 25.0, 40.0, "mid-stance", _SHAPE_1),
    ControlPoint("ap_force_n", 40.0, -150.0, "posterior force rising", _SHAPE_1),
    ControlPoint("ap_force_n", 48.0, -265.0, "posterior force peak at push-off", _SHAPE_1),
    ControlPoint("ap_force_n", 56.0, -120.0, "release before toe-off", _SHAPE_1),
    ControlPoint("ap_force_n", 62.0, 0.0, "unloaded swing (held to 100 %)", _SHAPE_1),
    ControlPoint("ie_torque_nmm", 0.0, 0.0, "no torque at heel strike", _SHAPE_1),
    ControlPoint("ie_torque_nmm", 5.0, -1000.0, "small negative torque in loading response", _SHAPE_1),
    ControlPoint("ie_torque_nmm", 15.0, 1500.0, "torque reversal", _SHAPE_1),
    ControlPoint("ie_torque_nmm", 30.0, 2500.0, "mid-stance", _SHAPE_1),
    ControlPoint("ie_torque_nmm", 42.0, 6000.0, "torque peak in terminal stance", _SHAPE_1),
    ControlPoint("ie_torque_nmm", 55.0, 2000.0, "release before toe-off", _SHAPE_1),
    ControlPoint("ie_torque_nmm", 62.0, 0.0, "unloaded swing (held to 100 %)", _SHAPE_1),
)


def public_points_iso14243_3(path: str | Path = PUBLIC_POINTS_CSV) -> dict[str, np.ndarray]:
    """The public ISO 14243-3 points (0..14 % of cycle) as read from the data file.

    Returns
    -------
    dict[str, numpy.ndarray]
        ``percent_cycle`` and the four displacement-control channels (deg, N, mm, deg).
    """
    table = read_table(path)
    for col in (PERCENT_COLUMN, *DISPLACEMENT_CHANNELS):
        if col not in table:
            raise TkrwearError(f"{Path(path).name}: missing column '{col}'; expected the ISO 14243-3 public table columns")
    return table


def _nodes(channel: str, public: dict[str, np.ndarray] | None, points: tuple[ControlPoint, ...]) -> tuple[np.ndarray, np.ndarray]:
    cps = sorted((cp for cp in points if cp.channel == channel), key=lambda cp: cp.percent)
    if public is not None:
        p = [*public[PERCENT_COLUMN], *(cp.percent for cp in cps)]
        v = [*public[channel], *(cp.value for cp in cps)]
    else:
        p = [cp.percent for cp in cps]
        v = [cp.value for cp in cps]
    return np.asarray(p, dtype=float), np.asarray(v, dtype=float)


def _build(kind: str, control: str, channels: dict[str, tuple[np.ndarray, np.ndarray]],
           approximate: dict[str, float], source: str, n_frames: int) -> Waveform:
    if isinstance(n_frames, bool) or not isinstance(n_frames, (int, np.integer)) or n_frames < 4:
        raise TkrwearError(f"{kind}: field 'n_frames' is {n_frames!r}; expected an integer >= 4")
    percent = 100.0 * np.arange(int(n_frames)) / int(n_frames)
    values = {name: periodic_curve(p, v)(percent) for name, (p, v) in channels.items()}
    return Waveform(kind=kind, control=control, percent_cycle=percent, channels=values,
                    approximate_from_percent=min(approximate.values()),
                    source=f"{source}; {int(n_frames)} frames per cycle", approximate_channels=approximate)


def iso14243_3(n_frames: int = 100) -> Waveform:
    """ISO 14243-3 displacement-control gait cycle (flexion, axial force, AP displacement, IE rotation).

    Each channel is the periodic shape-preserving cubic Hermite curve through the public points
    at 0..14 % (reproduced exactly) and the control points of :data:`CONTROL_POINTS_3`, sampled
    at :math:`p_k = 100 k / N`. Values beyond 14 % are approximate
    (``approximate_from_percent = 14``). Because the curve never overshoots its nodes, the
    extrema are the node extrema: flexion 0..58 deg (58 at 70 %), axial force 167.6..2600 N,
    AP displacement -5.2..0 mm, IE rotation -5.7..+1.9 deg.

    Parameters
    ----------
    n_frames : int
        Frames per cycle (>= 4). With a multiple of 100 every public point and control point is a
        frame.

    Returns
    -------
    Waveform
        ``kind='iso14243_3'``, ``control='displacement'``.
    """
    public = public_points_iso14243_3()
    channels = {c: _nodes(c, public, CONTROL_POINTS_3) for c in DISPLACEMENT_CHANNELS}
    approximate = {c: PUBLIC_LAST_PERCENT for c in DISPLACEMENT_CHANNELS}
    source = ("ISO 14243-3 public points 0..14 % (zulianp/utopia iso-14243-3.csv) + assumed control points "
              "(tkrwear_cli/loading/iso14243.py, docs/loading.md)")
    return _build("iso14243_3", "displacement", channels, approximate, source, n_frames)


def iso14243_1(n_frames: int = 100) -> Waveform:
    """ISO 14243-1 force-control gait cycle (flexion, axial force, AP force, IE torque).

    Flexion and axial force are those of :func:`iso14243_3` (the two parts share them; public to
    14 %). AP force (N) and IE torque (N mm) are the periodic shape-preserving curves through the
    control points of :data:`CONTROL_POINTS_1` and are approximate over the whole cycle
    (``approximate_channels`` gives 0 for them), so ``approximate_from_percent = 0``.
    Use with :class:`SoftTissueRestraint` / :func:`restraint_force`.

    Parameters
    ----------
    n_frames : int
        Frames per cycle (>= 4).

    Returns
    -------
    Waveform
        ``kind='iso14243_1'``, ``control='force'``.
    """
    public = public_points_iso14243_3()
    channels = {c: _nodes(c, public, CONTROL_POINTS_3) for c in ("flexion_deg", "axial_force_n")}
    channels |= {c: _nodes(c, None, CONTROL_POINTS_1) for c in ("ap_force_n", "ie_torque_nmm")}
    approximate = {"flexion_deg": PUBLIC_LAST_PERCENT, "axial_force_n": PUBLIC_LAST_PERCENT,
                   "ap_force_n": 0.0, "ie_torque_nmm": 0.0}
    source = ("ISO 14243-1: flexion and axial force as ISO 14243-3 (public 0..14 %); AP force and IE torque "
              "assumed control points (tkrwear_cli/loading/iso14243.py, docs/loading.md)")
    return _build("iso14243_1", "force", {c: channels[c] for c in FORCE_CHANNELS}, approximate, source, n_frames)


@dataclass(frozen=True)
class SoftTissueRestraint:
    """Linear soft-tissue restraint of a force-controlled knee simulator (ISO 14243-1).

    Parameters
    ----------
    ap_stiffness_n_per_mm : float
        AP spring stiffness :math:`k_{AP}` (N/mm), >= 0.
    ie_stiffness_nmm_per_deg : float
        IE torsional stiffness :math:`k_{IE}` (N mm/deg), >= 0.
    ap_free_mm : float
        Half-width of an AP free zone with no restraint (mm), >= 0; 0 for a purely linear spring.
    ie_free_deg : float
        Half-width of an IE free zone (deg), >= 0.
    source : str
        Where the values come from.
    """

    ap_stiffness_n_per_mm: float
    ie_stiffness_nmm_per_deg: float
    ap_free_mm: float = 0.0
    ie_free_deg: float = 0.0
    source: str = "user"

    def __post_init__(self) -> None:
        for name in ("ap_stiffness_n_per_mm", "ie_stiffness_nmm_per_deg", "ap_free_mm", "ie_free_deg"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0.0:
                raise TkrwearError(f"soft-tissue restraint ({self.source}): field '{name}' is {value}; expected a finite number >= 0")


_RESTRAINT_BASIS = (
    "assumption: values recalled from secondary literature on ISO 14243-1, not verified against the "
    "standard (sold by ISO) or a retrieved source; see docs/loading.md"
)

_GAP_BASIS = (
    "assumption: free zones of +-2.5 mm AP and +-6 deg IE recalled from secondary literature on the 2009 "
    "edition, not verified against the standard or a retrieved source; see docs/loading.md"
)

RESTRAINTS: dict[str, SoftTissueRestraint] = {
    "iso14243_1_2009": SoftTissueRestraint(9.3, 130.0, source="ISO 14243-1:2009 as recalled; " + _RESTRAINT_BASIS),
    "iso14243_1_2009_gaps": SoftTissueRestraint(9.3, 130.0, 2.5, 6.0,
                                                source="ISO 14243-1:2009 as recalled, with free zones; "
                                                + _RESTRAINT_BASIS + "; " + _GAP_BASIS),
    "iso14243_1_2002": SoftTissueRestraint(30.0, 600.0, source="ISO 14243-1:2002 as recalled; " + _RESTRAINT_BASIS),
}
#: the preset of a config that names none (``gait.restraint``)
DEFAULT_RESTRAINT_NAME = "iso14243_1_2009"
DEFAULT_RESTRAINT = RESTRAINTS[DEFAULT_RESTRAINT_NAME]


def restraint_force(ap_mm: float | np.ndarray, ie_deg: float | np.ndarray,
                    restraint: SoftTissueRestraint = DEFAULT_RESTRAINT) -> tuple[float | np.ndarray, float | np.ndarray]:
    """Restoring AP force and IE torque of the soft-tissue restraint.

    .. math::

        F_{AP} = -k_{AP}\\,\\operatorname{sign}(u)\\,\\max(|u| - g_{AP}, 0), \\qquad
        T_{IE} = -k_{IE}\\,\\operatorname{sign}(\\theta)\\,\\max(|\\theta| - g_{IE}, 0)

    with :math:`u` the AP displacement (mm), :math:`\\theta` the IE rotation (deg) and
    :math:`g` the free-zone half-widths.

    Parameters
    ----------
    ap_mm : float or numpy.ndarray
        AP displacement from the neutral position (mm).
    ie_deg : float or numpy.ndarray
        IE rotation from the neutral position (deg).
    restraint : SoftTissueRestraint
        Stiffnesses and free zones.

    Returns
    -------
    ap_force_n : float or numpy.ndarray
        Restoring AP force (N), opposite in sign to ``ap_mm``.
    ie_torque_nmm : float or numpy.ndarray
        Restoring IE torque (N mm), opposite in sign to ``ie_deg``.
    """
    u = np.asarray(ap_mm, dtype=float)
    t = np.asarray(ie_deg, dtype=float)
    f = -restraint.ap_stiffness_n_per_mm * np.sign(u) * np.maximum(np.abs(u) - restraint.ap_free_mm, 0.0)
    m = -restraint.ie_stiffness_nmm_per_deg * np.sign(t) * np.maximum(np.abs(t) - restraint.ie_free_deg, 0.0)
    return (float(f) if f.ndim == 0 else f), (float(m) if m.ndim == 0 else m)



def restraint_stiffness(ap_mm: float, ie_deg: float,
                        restraint: SoftTissueRestraint = DEFAULT_RESTRAINT) -> tuple[float, float]:
    """Derivatives of :func:`restraint_force`: ``(dF_AP/du, dT_IE/dtheta)`` (N/mm, N mm/deg).

    .. math::

        \\frac{dF_{AP}}{du} = -k_{AP}\\,[|u| > g_{AP}], \\qquad
        \\frac{dT_{IE}}{d\\theta} = -k_{IE}\\,[|\\theta| > g_{IE}]

    (the springs are piecewise linear; at the edge of a free zone, ``|u| = g > 0``, the free side's
    slope 0 is taken; without a free zone, ``g = 0``, the spring's slope everywhere).
    """
    def slope(x, k, g):
        return -float(k) if (g == 0.0 or abs(float(x)) > g) else 0.0

    return (slope(ap_mm, restraint.ap_stiffness_n_per_mm, restraint.ap_free_mm),
            slope(ie_deg, restraint.ie_stiffness_nmm_per_deg, restraint.ie_free_deg))

WAVEFORMS: dict[str, Callable[..., Waveform]] = {"iso14243_3": iso14243_3, "iso14243_1": iso14243_1}
