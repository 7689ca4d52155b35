"""Former module of the deformable knee gait solver, now the package :mod:`tkrwear_cli.fem.knee`.

Kept only so that pickles written before the split still load: ``simulate/gait_state.pkl`` and
the gait checkpoints in ``simulate.partial`` name their classes by this module
(``tkrwear_cli.fem.knee_gait.Kinematics``, ``FrameRecord``, ``CycleSummary``). Import from
:mod:`tkrwear_cli.fem.knee`.
"""

from tkrwear_cli.fem.knee import (  # noqa: F401
    G_ACT,
    CycleSummary,
    FrameRecord,
    GaitCheckpoint,
    Kinematics,
    KneeGaitModel,
    KneeGaitResult,
    PosedCondyle,
    gait_frames,
    run_knee_gait,
    save_fields,
)
