#!/usr/bin/env bash
# The user's main job on the AMK: mesh, simulate, identify-k, predict and diagnose against the
# shipped knee-simulator data (seed Tables 6-7), with progress on every stage.
#
# Contact (DEMO_SOLVER): j2 (default) = the deformable J2 insert between the rigid femur and
# tray at mesh level low, articular and backside surfaces, 24 frames per ISO 14243-3 cycle and a
# geometry update every 0.5 Mc (the defaults are 50 frames and 0.25 Mc; these halve the time);
# rigid = the rigid-body fast path (rigid_j2rb, articular surface only, no backside, ~2 min).
# Loading: ISO 14243-3, approximate beyond the public 0-14 % of the cycle; AMK dimensions are
# assumptions (docs/geometry.md).
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-.venv/bin}  # override to run with another venv
DATA=data/knee_simulator_amk_interval_wear.csv
SOLVER=${DEMO_SOLVER:-j2}
RUN=${RUN:-runs/demo_amk_$SOLVER}
rm -rf "$RUN"
T0=$(date +%s)
if [ "$SOLVER" = rigid ]; then
  MAT='material.name="rigid_j2rb"'; FRAMES=50; UPD=0.25
else
  MAT='material.name="j2"'; FRAMES=24; UPD=0.5
fi
echo "== 1/5 mesh (AMK dovetail, level low, $SOLVER)"
$BIN/tkrwear mesh configs/designs/amk_dovetail.toml --run "$RUN" --set 'mesh.level="low"' \
  --set "$MAT" --set gait.n_frames=$FRAMES --set wear.update_mc=$UPD
echo "== 2/5 simulate (ISO 14243-3 cycles until the backside micromotion settles)"
$BIN/tkrwear simulate --run "$RUN"
# identify-k and predict (energy_mo) both read only mesh + simulate, so they run side by side,
# one core each; their lines are prefixed.
echo "== 3/5 identify-k (mean of the six implants, 0.5 Mc intervals)  |  4/5 predict (energy_mo, geometry updates to 5 Mc, creep)"
$BIN/tkrwear identify-k --run "$RUN" --measured $DATA --implant mean 2>&1 | sed -u 's/^/[identify-k] /' &
IK=$!
$BIN/tkrwear predict --run "$RUN" --measured $DATA 2>&1 | sed -u 's/^/[predict] /' &
PR=$!
wait $IK || { echo "identify-k failed" >&2; exit 1; }
wait $PR || { echo "predict failed" >&2; exit 1; }
echo "== 5/5 diagnose (calibration, out-of-sample skill against baselines, effects or ambiguity, 5 Mc band, next test)"
$BIN/tkrwear diagnose --run "$RUN" --measured $DATA
echo
echo "demo ($SOLVER) took $(( $(date +%s) - T0 )) s; the files it wrote in $RUN/ (ParaView: docs/paraview.md):"
# listed from the run directory itself (emptied above), so only files this run wrote appear
(cd "$RUN" && find . -type f \( -name '*.png' -o -name '*.md' -o -name '*.csv' -o -name '*.xdmf' -o -name '*.toml' \) \
   -not -path './predict/worn/*' | sort | sed 's|^\./|  |')
echo "  predict/worn/*/: $(find "$RUN/predict/worn" -name 'worn_*.xdmf' | wc -l) worn inserts (worn_NN.xdmf + .msh + .stl)"
