# Paper Fig. 15: the 10-client Hopper setting; centralized TD3-BC, TD3-BC with return-weighted data
# rebalancing (td3bc-rb), and FEDORA. The centralized baselines get the paper's budget of 5e5 steps.
name: fig15-rebalancing
base: hopper-expert-medium
set: {offline_steps: 500000}
grid:
  algorithm: [centralized, td3bc-rb, fedora]
  seed: [0, 1, 2, 3]
note: Paper setting; not run here in full.
