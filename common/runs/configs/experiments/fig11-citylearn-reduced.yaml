# Paper Fig. 11 (CityLearn), reduced to what this 2-core machine allows beside the other grids: 2 seeds and
# 30 rounds (evaluated every 5) instead of 4 seeds and 150 rounds.
name: fig11-citylearn-reduced
base: citylearn
set: {rounds: 30, eval_every: 5}
grid:
  algorithm: [fedora, fed-a, fed-ac, fed-ac-prox, hdafl, centralized]
  seed: [0, 1]
note: >
  Reduced from fig11-citylearn (150 rounds, 4 seeds). Not run yet: sized from the Hopper config's measured
  12.4-14.7 s for a 10-client batched round of 380 local steps (CityLearn's networks differ only in their
  first and last layers) plus about 10 s for each evaluation of 10 weeks, about 6-8 min a federated run.
