# Issue 29: bf16 against fp32 for the baselines, before `precision: auto` can become the experiments' default.
# Fed-AC trains on the batched engine's federated path (as FEDORA, checked by precision-hopper); centralized
# TD3-BC on the batched engine's offline path (one member: the pooled data). Each cell's two seeds share
# their data, seeds and evaluation episodes across precisions, so the two precisions compare seed by seed.
name: precision-baselines
base: hopper-expert-medium
set: {rounds: 50, eval_every: 5, engine: batched}
grid:
  algorithm: [fed-ac, centralized]
  precision: [fp32, bf16]
  seed: [0, 1]
note: >
  bf16 (matmuls under autocast; weights, Adam moments, targets and losses in fp32) against fp32 on the Hopper
  5 expert + 5 medium TQC data, 50 rounds, 2 seeds a cell: agreement within seed noise is what the
  validation asks, not equality.
