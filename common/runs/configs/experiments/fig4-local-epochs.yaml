# Paper Fig. 4(a): FEDORA on Fig. 2's Hopper setting with fewer or more local epochs per round.
# The paper's text does not list the values; these span 1 to 20 epochs.
name: fig4-local-epochs
base: hopper-expert-medium
set: {client_mix: {expert: 25, medium: 25}, clients_per_round: 20}
grid:
  local_epochs: [1, 5, 10, 20]
  seed: [0, 1, 2, 3]
note: Paper setting; not run here in full.
