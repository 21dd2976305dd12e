# CityLearn (the paper's appendix "Federated Offline RL experiments with CityLearn", Fig. 11): 10 clients, 5 with
# data of the High and 5 of the Low SAC behaviour policy, |D_i| = 5000 each, all 10 in every round, 20 local
# epochs a round (K = 20 * floor(5000 / 256) = 380 local steps), 150 rounds. The environment is CityLearn's
# 2020 district (9 buildings) under one central controller of its 16 thermal stores, one week an episode; the
# return is the kWh of grid import saved against idle stores (common/tasks/citylearn/env.py; docs/tasks.md "CityLearn").
# Normalized score: 0 = every store idle, 100 = the best SAC checkpoint (common/tasks/citylearn/behaviours/).
name: citylearn-fedora
task: citylearn
algorithm: fedora
client_mix: {high: 5, low: 5}
transitions_per_client: 5000
local_epochs: 20
rounds: 150
eval_every: 10
eval_episodes: 10
final_eval_episodes: 20
seed: 0
