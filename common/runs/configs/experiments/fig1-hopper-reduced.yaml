# Paper Fig. 1, reduced to what about two hours of a 2-core machine allow: 2 seeds and 50 rounds
# (evaluated every 5) instead of 4 seeds and 750 rounds.
name: fig1-hopper-reduced
base: hopper-expert-medium
set: {rounds: 50, eval_every: 5, precision: fp32}
grid:
  algorithm: [fedora, fed-a, fed-ac, centralized, individual]
  seed: [0, 1]
note: >
  Reduced from the paper's 750 rounds and 4 seeds (fig1-hopper.yaml) to 50 rounds and 2 seeds, sized from
  the measured 12.4-14.7 s of a 10-client batched round (fp32, 2 cores). Ran here, beside other work: a
  run's wall time (the table's) was 26 min for FEDORA, 13-14 min for Fed-A and Fed-AC, 2 min for
  centralized TD3-BC and 25 min for individual (whose 10 learners train one after another).
