# Paper Fig. 11 (CityLearn), reduced to what this 2-core machine allows beside the other grids: 2 seeds and
# 30 rounds (evaluated every 5) instead of 4 seeds and 150 rounds.
name: fig11-citylearn-reduced
base: citylearn
set: {rounds: 30, eval_every: 5}
grid:
  algorithm: [fedora, fed-a, fed-ac, fed-ac-prox, hdafl, centralized]
  seed: [0, 1]
note: >
  Reduced from fig11-citylearn (150 rounds, 4 seeds).
