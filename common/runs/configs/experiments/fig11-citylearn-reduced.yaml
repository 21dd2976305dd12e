# Paper Fig. 11 (CityLearn), reduced to what this 2-core machine allows: FEDORA against Fed-A, Fed-AC and
# centralized TD3-BC, 2 seeds and 30 rounds (evaluated every 5) instead of 6 algorithms, 4 seeds and 150 rounds.
name: fig11-citylearn-reduced
base: citylearn
set: {rounds: 30, eval_every: 5}
grid:
  algorithm: [fedora, fed-a, fed-ac, centralized]
  seed: [0, 1]
note: >
  Reduced from fig11-citylearn (6 algorithms, 150 rounds, 4 seeds). Ran here in about 1 h 30 min: a 10-client
  batched round took 15-23 s on the quiet machine (2 threads, fp32), a federated run 9-14 min with its
  evaluations. Fed-AC-Prox and HDAFL are in fig11-citylearn only.
