# Issue 29: walker2d, 5 expert + 5 medium clients of the TQC behaviour data (|D_i| = 5000, all 10 every round,
# 20 local epochs: K = 380) at 200 rounds and 2 seeds: FEDORA against Fed-AC and centralized TD3-BC on the
# same data.
name: walker2d-200
base: hopper-expert-medium
set: {task: walker2d, rounds: 200, eval_every: 10}
grid:
  algorithm: [fedora, fed-ac, centralized]
  seed: [0, 1]
note: >
  200 of the paper's 750 rounds, 10 clients (the paper's Fig. 2 has 50, 20 a round), 2 seeds, the paper's
  hyper-parameters, at the default precision. Run each cell's seeds together (--together 2). On the 2-core AMD
  EPYC with AVX512-BF16 (bf16), walker2d's two FEDORA seeds together at 1 thread, beside a second such
  process, took 19-37 s a round (median 20 s): 1.6 h for the pair; centralized TD3-BC 1-1.5 s a round.
