# Paper Fig. 11 (appendix, CityLearn): 10 clients (5 High, 5 Low SAC data, 5000 transitions each), all in
# every round, 150 rounds of 20 local epochs; FEDORA against the federated baselines and centralized TD3-BC.
# The paper does not say how many seeds; 4 as its other figures.
name: fig11-citylearn
base: citylearn
grid:
  algorithm: [fedora, fed-a, fed-ac, fed-ac-prox, hdafl, centralized]
  seed: [0, 1, 2, 3]
note: >
  Paper setting. Not run here: a federated run of 150 rounds is about 1 h by fig11-citylearn-reduced's
  measured 20-27 s round, about 24 h for the grid.
