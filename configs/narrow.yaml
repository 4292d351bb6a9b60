# The first version's world: scene.xml, whose camera flies 300 mm above the desk with a 40 deg field
# of view and sees a 218 mm square. Kept as the hard case: by `pemj diagnose` an affine code -> position
# map explains only 36 % of the position variance there, and offline F ends at 0.68 x predict-the-mean
# (results/world/scene_narrow/). Combine it with an experiment: --config configs/exp4.yaml --config configs/narrow.yaml
sim:
  scene: scene.xml
