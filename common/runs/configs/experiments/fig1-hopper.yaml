# Paper Fig. 1: Hopper, 10 clients (5 expert + 5 medium, |D_i| = 5000), all clients every round, 20 local
# epochs (K = 380), 750 rounds; FEDORA, Fed-A, Fed-AC, centralized TD3-BC on the pooled data, and each client
# alone (reported per behaviour level). 4 seeds.
name: fig1-hopper
base: hopper-expert-medium
grid:
  algorithm: [fedora, fed-a, fed-ac, centralized, individual]
  seed: [0, 1, 2, 3]
note: >
  Paper setting. Not run here in full: one 10-client round takes 12.4-14.7 s on the batched engine (fp32,
  2 cores, docs/performance.md), so 750 rounds x 3 federated algorithms x 4 seeds is about 35 h. See
  fig1-hopper-reduced.yaml.
