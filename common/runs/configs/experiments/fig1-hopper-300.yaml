# Issue 29: the paper's Fig. 1 setting (Hopper, 5 expert + 5 medium clients of the TQC behaviour data,
# |D_i| = 5000, all 10 every round, 20 local epochs: K = 380) at 300 rounds and 3 seeds: a horizon where
# FEDORA's local decay can fire and its seeds can settle, with an interval from 3 seeds. Its fp32 reference
# (FEDORA and Fed-AC, seed 0) is hopper-300.
name: fig1-hopper-300
base: hopper-expert-medium
set: {rounds: 300, eval_every: 10}
grid:
  algorithm: [fedora, fed-a, fed-ac, centralized]
  seed: [0, 1, 2]
note: >
  300 of the paper's 750 rounds, 3 of its 4 seeds, the paper's hyper-parameters, at the default precision (bf16
  where the host computes it natively: docs/performance.md validates it). Train each cell's seeds together
  (--together 3).
