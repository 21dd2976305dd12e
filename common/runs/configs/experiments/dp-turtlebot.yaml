# Issue 30: TurtleBot's score against the client-level DP noise multiplier z (0, 0.1, 0.5, 1.0), adaptive
# clipping (C from 1.0 towards the median update norm), equal weights (DP leaves J_i and |D_i| out of them);
# epsilon at delta = 1e-5 is in each run's summary.json. FEDORA and uniform-weighted FEDORA without DP beside.
name: dp-turtlebot
base: turtlebot
set: {rounds: 100, dp_delta: 1.0e-5, precision: fp32}
cells:
  - {name: fedora, set: {}}
  - {name: uniform, set: {weighting: uniform}}
  - {name: dp-z0, set: {weighting: uniform, dp: adaptive, dp_noise_multiplier: 0.0}}
  - {name: dp-z0.1, set: {weighting: uniform, dp: adaptive, dp_noise_multiplier: 0.1}}
  - {name: dp-z0.5, set: {weighting: uniform, dp: adaptive, dp_noise_multiplier: 0.5}}
  - {name: dp-z1.0, set: {weighting: uniform, dp: adaptive, dp_noise_multiplier: 1.0}}
grid:
  seed: [0, 1]
note: >
  12 TurtleBot runs of 100 rounds; trained together (--together 12) they take about 1.3 h of a quiet 2-core
  machine (8 of them took 30 s a round with 2 threads on the AMD EPYC). With all 20 clients every round and
  replace-one accounting, 100 rounds at z = 1.0 give a large epsilon (see docs/robustness.md); the table shows
  the score it costs.
