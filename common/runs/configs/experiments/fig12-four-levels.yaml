# Paper Fig. 12: Hopper, 50 clients from four behaviour levels (12 expert, 12 medium, 14 random, 12
# medium-replay), FEDORA with 20 % to 100 % of the clients in each round.
name: fig12-four-levels
base: hopper-expert-medium
set: {client_mix: {expert: 12, medium: 12, random: 14, medium-replay: 12}}
grid:
  clients_per_round: [10, 25, 50]
  seed: [0, 1, 2, 3]
note: Paper setting; not run here (50 clients a round at the largest setting).
