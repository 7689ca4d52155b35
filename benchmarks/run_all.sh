#!/usr/bin/env bash
# Full-resolution accuracy and speed runs; tables go to benchmarks/out/.
set -euo pipefail
cd "$(dirname "$0")"
PY=../.venv/bin/python
for b in hertz_convergence mindlin_partial_slip table8 speed update_interval aspect_ratio knee_gait_speed knee_femur_ml knee_micromotion knee_lock_play knee_design_studies knee_mesh_convergence knee_frame_spacing knee_solver_paths knee_predict_memory knee_friction_law_cocr identify_k_all force_vs_displacement; do
  echo "== $b"; $PY $b.py
done
