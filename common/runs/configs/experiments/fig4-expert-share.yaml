# Paper Fig. 4(c): FEDORA on Fig. 2's Hopper setting with 20 % to 80 % of the 50 clients holding expert data
# (the rest medium).
name: fig4-expert-share
base: hopper-expert-medium
set: {clients_per_round: 20}
grid:
  client_mix: [{expert: 10, medium: 40}, {expert: 25, medium: 25}, {expert: 40, medium: 10}]
  seed: [0, 1, 2, 3]
note: Paper setting; not run here in full.
