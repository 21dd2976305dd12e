# Paper Fig. 2 on walker2d: 50 clients (25 expert + 25 medium, |D_i| = 5000), 20 sampled each round, 20 local
# epochs; FEDORA, every federated baseline and centralized TD3-BC, 4 seeds.
name: fig2-walker2d
base: hopper-expert-medium
set: {task: walker2d, client_mix: {expert: 25, medium: 25}, clients_per_round: 20}
grid:
  algorithm: [fedora, fed-a, fed-ac, fed-ac-prox, hdafl, centralized]
  seed: [0, 1, 2, 3]
note: >
  Paper setting. Not run here: a 20-client round costs about twice the measured 12.4-14.7 s of a 10-client
  batched round (fp32, 2 cores), about 6 h per 750-round run.
