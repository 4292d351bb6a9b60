# The authors' program as pemj's look-up world (issue 37): every behaviour of theirs that docs/fidelity.md puts
# behind a flag, switched on. Combine it with an experiment, after it:
#   pemj run --config configs/exp4.yaml --config configs/authors.yaml
#   pemj grid --configs configs/exp4.yaml configs/exp7.yaml --with configs/authors.yaml --seeds 10
# The frames are the v3 scan (the default scene), the same frames `pemj dataset --authors-pickle` gives their
# program, and the CAE is the one that scan ships with (tools/authors/export_cae.py converts it for them).
sim:
  world: lookup                        # fidelity row 1-2: their simulator, one frame per mm of a Bresenham path
dataset:
  test_draw: authors                   # row 7: their own draw, np.random.seed(10); np.random.choice(range(N), 200),
                                       # duplicates possible: on the same file order, their 200 test frames
cae:
  # The CAE the v3 scan ships with, named by its file name (a shipped CAE: found from any folder), because the
  # test set drawn with replacement changes the training split that names a cached CAE (else one would be
  # trained anew, 40 epochs). Its training split held out pemj's own test draw, so some of this test set's
  # frames were seen in training; both sides share it.
  weights: cae-light-e40-s0-2fe7763c560503db-f737ea0988e65201.pt
models:
  learning_rate: 0.001                 # row 9: Adadelta's default in the Keras their program runs on here
                                       # (tf-keras 2.21, tools/authors/requirements.txt); 1.0 was Keras 1's
goals:
  authors_two_sample_update: true      # row 20: train_batch on the 2 oldest of the 16 codes
monitor:
  min_errors_for_slope: 4              # row 11: a slope from 4 errors
  threshold_units: absolute            # row 26: their constants on the raw slopes
  authors_switch_bug: true             # rows 15-16: the argsort bug, and a random goal that may be the current
  authors_skip_updates_on_random: true # row 19: a random command at t % 40 == 0 skips the MSE, sigma and B update
  # Row 18, authors_crash_on_first_random, stays off: it only ends a run whose iteration 0 is a random command
  # (3 % of seeds; seed 0 of exp4 is one), and changes nothing in a run that goes on. A run of theirs that
  # exits there is counted by the harness.
evaluation:
  competence: false                    # their program has no such measure; the comparison is on the paper's
