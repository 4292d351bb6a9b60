#!/bin/bash
# Screen one 7-joint arm design by the learnability criterion, as the camera sweep screened its variants
# (results/world/calibration/screen.sh): a motor sample of 6,241 poses, a 10-epoch CAE and 800 offline updates.
#   bash results/world/arm7/screen.sh NAME DESIGN.json   (from the repository root)
set -euo pipefail
name=$1
work=${TMPDIR:-/tmp}/pemj-arm7-screen/$name
rm -rf "$work" && mkdir -p "$work" && cp -r mjcf "$work/mjcf"
python3 results/world/arm7/make_arm.py "$2" "$work/mjcf/arm7.xml" ${ROUND:+--round} > "$work/drive.json"
pemj diagnose --set sim.scene="$work/mjcf/scene_v3_arm7.xml" --set dataset.grid_step_mm=10 \
  --set dataset.grid_max_mm=780 --set cae.epochs=10 --updates 800 --out "results/world/arm7/screen/$name" \
  --title "arm7 screen: $name"
cp "$2" "results/world/arm7/screen/$name/design.json"
cp "$work/drive.json" "results/world/arm7/screen/$name/drive.json"
