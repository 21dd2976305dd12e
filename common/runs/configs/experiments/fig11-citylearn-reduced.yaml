# Paper Fig. 11 (CityLearn), reduced to what this 2-core machine allows: FEDORA against Fed-A, Fed-AC and
# centralized TD3-BC, 3 seeds and 30 rounds (evaluated every 5) instead of 6 algorithms, 4 seeds and 150 rounds.
# The behaviour levels lie between idle stores (score 0) and SAC's best (100): docs/tasks.md "CityLearn".
name: fig11-citylearn-reduced
base: citylearn
set: {rounds: 30, eval_every: 5, engine: batched}
grid:
  seed: [0, 1, 2]
  algorithm: [fedora, fed-a, fed-ac, centralized]
note: >
  Reduced from fig11-citylearn (6 algorithms, 150 rounds, 4 seeds). With the earlier levels a 10-client batched
  round took 15-23 s on the quiet machine (2 threads, fp32), a federated run 9-14 min with its evaluations, so
  the 12 runs are about 2 h 30 min with each seed's data. Fed-AC-Prox and HDAFL are in fig11-citylearn only.
