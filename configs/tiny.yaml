# A tiny world and run for tests and smoke checks: a 50 mm scan grid (16 x 16 frames), a CAE
# trained for 2 epochs, 40 iterations. Not a scientific configuration.
dataset:
  grid_step_mm: 50.0      # 256 frames instead of 24,964: seconds, not minutes
  grid_max_mm: 750.0      # the grid must end on a multiple of its step
  test_size: 20           # the test set must fit in the small scan
cae:
  epochs: 2               # enough to give codes that vary with the view
run:
  iterations: 40          # a few MSE-buffer updates (every 40) and goal switches are not needed here
  checkpoint_every: 10    # several checkpoints to resume from
  video_frames: 5
  reference_updates: 50   # the offline reference F: a few updates, not the default 1500
