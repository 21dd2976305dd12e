# Issue 29: the first two runs of the 300-round Hopper grid, made in fp32 before `precision: auto` became the
# default (2026-12-24, an AMD EPYC with AVX512-BF16, 1 thread each, side by side). The grid itself is
# fig1-hopper-300, at the default precision (bf16 on such a host); these two stay as its fp32 reference for
# FEDORA and Fed-AC, seed 0.
name: hopper-300
base: hopper-expert-medium
set: {rounds: 300, eval_every: 10, precision: fp32}
grid:
  algorithm: [fedora, fed-ac]
  seed: [0]
note: >
  fig1-hopper-300's setting (Hopper, 5 expert + 5 medium TQC clients, |D_i| = 5000, all 10 every round, K = 380,
  the paper's hyper-parameters) in fp32, seed 0. At 1 thread each, side by side: FEDORA 28-38 s a round
  (17-21 s once alone), Fed-AC 24-32 s; 2.4-2.6 h a run.
