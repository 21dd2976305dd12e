# TD3-BC's state normalization (Fujimoto & Gu 2021) with and without, for centralized TD3-BC and FEDORA on
# Hopper and HalfCheetah: the measurement that chooses the default of task offline. The authors' FEDORA code
# does not normalize, so the paper's tasks keep none. Reduced to fit a 2-core machine: 4 clients (2 expert +
# 2 medium, |D_i| = 5000, K = 380 local steps), 30 rounds evaluated every 5, 2 seeds.
name: state-normalization
base: hopper-expert-medium
set: {client_mix: {expert: 2, medium: 2}, rounds: 30, eval_every: 5, precision: fp32}
grid:
  task: [hopper, halfcheetah]
  algorithm: [fedora, centralized]
  state_normalization: [none, federated]
  seed: [0, 1]
note: >
  Sized from the measured 12.4-14.7 s of a 10-client batched Hopper round (fp32, 2 cores). Ran here at one
  thread per run, the Hopper and the HalfCheetah cells as two processes side by side: a FEDORA round took
  about 20 s (up to 45 s while tests ran beside it, in the seed-0 runs with normalization), a FEDORA run
  11-14 min, a centralized run about 3 min; about 55 min for the grid.
