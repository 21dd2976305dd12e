# Paper Fig. 4(b): FEDORA on Fig. 2's Hopper setting with 10 % to 100 % of the 50 clients in each round.
name: fig4-participation
base: hopper-expert-medium
set: {client_mix: {expert: 25, medium: 25}}
grid:
  clients_per_round: [5, 10, 20, 50]
  seed: [0, 1, 2, 3]
note: Paper setting; not run here in full.
