#!/bin/bash
# The calibration sweep's screening (docs/world.md): one camera geometry, a 10 mm scan grid (6,241 frames),
# a 10-epoch CAE and 800 offline updates, about 2 minutes on the 2-core machine.
#   bash results/world/calibration/screen.sh NAME HEIGHT_MM FOVY_DEG   (from the repository root)
set -euo pipefail
name=$1
work=${TMPDIR:-/tmp}/pemj-calibration/$name
python3 results/world/calibration/make_variant.py "$work" "$2" "$3"
pemj diagnose --set sim.scene="$work/scene.xml" --set dataset.grid_step_mm=10 --set dataset.grid_max_mm=780 \
  --set cae.epochs=10 --updates 800 --out "results/world/calibration/$name" --title "$name"
