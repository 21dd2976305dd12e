# Paper Fig. 3: Hopper, 50 clients (25 expert + 25 random, |D_i| = 5000), 20 sampled each round; FEDORA
# against centralized TD3-BC on the pooled data. 4 seeds.
name: fig3-hopper-expert-random
base: hopper-expert-medium
set: {client_mix: {expert: 25, random: 25}, clients_per_round: 20}
grid:
  algorithm: [fedora, centralized]
  seed: [0, 1, 2, 3]
note: >
  Paper setting. Not run here in full (about 6 h per 750-round federated run on 2 cores).
