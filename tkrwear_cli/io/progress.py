"""Progress of the deformable gait in a stage: one line per converged frame with the time left.

``GaitProgress`` is the one progress callback of ``run_knee_gait`` that the stages use
(``stages.knee.knee_fields`` wraps a plain ``print``-like callable in it). A stage that runs
several gait runs (predict: one per geometry update; identify-k: one per interval) says so
with ``runs``; each run is bracketed by ``start_run`` / ``end_run``.

Estimates (printed with ``~``): the cycle's time left is the frames left in the cycle times
the mean wall time of this cycle's frames so far; the stage's is the frames left in the stage
times the mean wall time per frame of the stage so far. The frames left in the stage count
``cycles`` cycles per gait run (the number of cycles the last finished run took, else the
constructor's estimate); a run that needs more cycles raises the estimate when it starts them.
"""

from __future__ import annotations

import time
from typing import Callable


def format_duration(seconds: float) -> str:
    """``"42 s"``, ``"3 min 05 s"`` or ``"1 h 02 min"`` for a non-negative duration (s)."""
    s = max(0.0, float(seconds))
    if s < 60:
        return f"{s:.0f} s"
    if s < 3600:
        return f"{int(s // 60)} min {int(s % 60):02d} s"
    return f"{int(s // 3600)} h {int((s % 3600) // 60):02d} min"


class GaitProgress:
    """Per-frame progress lines of the deformable gait, with elapsed time and the time left.

    Parameters
    ----------
    say : receives each line (``print``, a prefixed printer, a list's ``append``).
    frames : frames per gait cycle.
    label : the stage's name, first word of each line.
    runs : gait runs the stage expects (geometry updates to simulate); 1 for simulate.
    unit : what a gait run is to the stage (``"update"`` in predict), named in the lines.
    cycles : cycles per gait run expected until a run has finished (``max_preconditioning_cycles``
        caps it in the stages).
    clock : time source in s (``time.perf_counter``; a test may pass its own).
    """

    def __init__(self, say: Callable[[str], None], frames: int, *, label: str = "simulate", runs: int = 1,
                 unit: str = "run", cycles: int = 2, clock: Callable[[], float] = time.perf_counter):
        self.say, self.frames, self.label, self.unit = say, int(frames), label, unit
        self.runs, self.cycles = max(int(runs), 1), max(int(cycles), 1)
        self.clock = clock
        self.t0 = clock()
        self.run = 0  #: gait runs started
        self.frames_done = 0  #: frames reported in the stage
        self.frame_s = 0.0  #: wall time of the reported frames, s
        self._cycle, self._cycle_frames, self._cycle_s = None, 0, 0.0
        #: (elapsed s, cycle time left s, stage time left s) of each line, for tests and callers
        self.history: list[tuple[float, float, float]] = []

    def start_run(self) -> None:
        """A gait run (one ``run_knee_gait``) starts."""
        self.run += 1
        self._cycle, self._cycle_frames, self._cycle_s = None, 0, 0.0

    def end_run(self, cycles_run: int) -> None:
        """The run took ``cycles_run`` cycles: the next runs are expected to take as many."""
        self.cycles = max(int(cycles_run), 1)

    def __call__(self, rec) -> None:
        """Report one converged ``FrameRecord``."""
        if self.run == 0:
            self.start_run()
        if rec.cycle != self._cycle:
            self._cycle, self._cycle_frames, self._cycle_s = rec.cycle, 0, 0.0
        self._cycle_frames += 1
        self._cycle_s += rec.wall_s
        self.frames_done += 1
        self.frame_s += rec.wall_s
        left_cycle = self.frames - rec.frame
        cycles_here = max(self.cycles, rec.cycle)
        left_stage = left_cycle + (cycles_here - rec.cycle) * self.frames \
            + max(self.runs - self.run, 0) * self.cycles * self.frames
        eta_cycle = left_cycle * self._cycle_s / self._cycle_frames
        eta_stage = left_stage * self.frame_s / self.frames_done
        elapsed = self.clock() - self.t0
        self.history.append((elapsed, eta_cycle, eta_stage))
        n = max(self.runs, self.run)
        run = f" {self.unit} {self.run}/{n}" if self.unit != "run" or n > 1 else ""
        self.say(f"  {self.label}{run} cycle {rec.cycle} frame {rec.frame:3d}/{self.frames} ({rec.percent:5.1f} %) "
                 f"F {rec.axial_force_n:7.1f} N  AP med/lat {rec.ap_micromotion_medial_um:6.1f}/"
                 f"{rec.ap_micromotion_lateral_um:6.1f} um  Newton {rec.newton_iterations:2d}  {rec.wall_s:5.1f} s  "
                 + ("" if getattr(rec, "applied_ap_force_n", None) is None else
                    f"AP {rec.ap_displacement_mm:+.3f} mm IE {rec.ie_rotation_deg:+.3f} deg (residual "
                    f"{rec.ap_force_residual_n:.1e} N / {rec.ie_torque_residual_nmm:.1e} N mm)  ")
                 + f"elapsed {format_duration(elapsed)}, left ~{format_duration(eta_cycle)} (cycle), "
                 f"~{format_duration(eta_stage)} ({self.label})")
