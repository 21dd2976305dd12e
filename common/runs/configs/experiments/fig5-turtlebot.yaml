# Paper Fig. 5 (TurtleBot): 20 clients (5 per behaviour, 300 transitions each), 100 rounds of 20 local
# epochs, FEDORA against every federated baseline and centralized TD3-BC, 4 seeds.
name: fig5-turtlebot
base: turtlebot
set: {rounds: 100, precision: fp32}
grid:
  algorithm: [fedora, fed-a, fed-ac, fed-ac-prox, hdafl, centralized]
  seed: [0, 1, 2, 3]
note: >
  Paper setting, run in full here (batched engine, fp32, 2 CPU cores).
