# Paper Fig. 11 (CityLearn), reduced to what this 2-core machine allows: FEDORA against Fed-A, Fed-AC and
# centralized TD3-BC, 3 seeds and 30 rounds (evaluated every 5) instead of 6 algorithms, 4 seeds and 150 rounds.
# The behaviour levels lie between idle stores (score 0) and SAC's best (100): docs/tasks.md "CityLearn".
name: fig11-citylearn-reduced
base: citylearn
set: {rounds: 30, eval_every: 5, engine: batched, precision: fp32}
grid:
  seed: [0, 1, 2]
  algorithm: [fedora, fed-a, fed-ac, centralized]
note: >
  Reduced from fig11-citylearn (6 algorithms, 150 rounds, 4 seeds). On these levels, at 1 thread beside another
  1-thread grid on the 2-core machine (fp32), a 10-client batched round took 35-65 s and a federated run 14-35
  min with its evaluations; centralized TD3-BC 4-5 min, each seed's data about 6 min. Fed-AC-Prox and HDAFL
  are in fig11-citylearn only.
