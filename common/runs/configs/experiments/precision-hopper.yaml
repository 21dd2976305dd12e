# bf16 against fp32 on the Hopper 10-client config (issue: bf16 becomes the default only if FEDORA and
# centralized TD3-BC reach fp32's scores within seed noise). The fp32 cells are fig1-hopper-reduced's
# fedora: the same base, rounds, evaluation and seeds, so the two reports compare cell by cell. Fed-AC and
# centralized TD3-BC have their own check, both precisions in one grid: precision-baselines.
name: precision-hopper
base: hopper-expert-medium
set: {rounds: 50, eval_every: 5, precision: bf16}
grid:
  algorithm: [fedora]
  seed: [0, 1]
note: >
  The bf16 half of the comparison; fp32 is fig1-hopper-reduced (run with the same 50 rounds and seeds).
