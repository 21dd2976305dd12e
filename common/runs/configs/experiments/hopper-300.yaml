# Issue 29: the paper's Fig. 1 setting (Hopper, 5 expert + 5 medium clients of the TQC behaviour data,
# |D_i| = 5000, all 10 every round, 20 local epochs: K = 380) at 300 rounds and 3 seeds: a horizon where
# FEDORA's local decay can fire and its seeds can settle, with an interval from 3 seeds.
name: hopper-300
base: hopper-expert-medium
set: {rounds: 300, eval_every: 10}
grid:
  algorithm: [fedora, fed-a, fed-ac, centralized]
  seed: [0, 1, 2]
note: >
  300 of the paper's 750 rounds, 3 of its 4 seeds, the paper's hyper-parameters. A 10-client batched round
  takes 12.4-14.7 s on the quiet 2-core Intel kind (fp32), so a federated run is about 1 h 10 min alone there;
  run each cell's seeds together (--together 3). On the AMD EPYC kind a run alone at 1 thread, beside a second
  such run on the other core, took 21-28 s a round (robust-hopper, 2026-12-24): about 2 h a federated run, so
  two processes (--seeds 0, --seeds 1 ..., each with --set torch_threads=1) take the nine federated runs in
  about 9 h. The first two runs (fedora and fed-ac, seed 0, 2026-12-24, on an AMD EPYC with AVX512-BF16, fp32)
  took 28-38 and 24-32 s a round side by side, 17-21 s for FEDORA alone: 2.4-2.6 h each. Centralized TD3-BC trains 380 steps a round on the pooled data.
