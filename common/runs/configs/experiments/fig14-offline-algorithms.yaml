# Paper Fig. 14: Fig. 3's Hopper setting (50 clients, 25 expert + 25 random, |D_i| = 5000): CQL and IQL
# (d3rlpy) and TD3-BC on the pooled data, against FEDORA with 20 clients a round. The pooled baselines get
# the paper's centralized budget of 5e5 steps.
name: fig14-offline-algorithms
base: hopper-expert-medium
set: {client_mix: {expert: 25, random: 25}, clients_per_round: 20, offline_steps: 500000}
grid:
  algorithm: [cql, iql, centralized, fedora]
  seed: [0, 1, 2, 3]
note: >
  Paper setting; not run here in full. CQL and IQL need d3rlpy (make d3rlpy).
