# Pendulum-v1 swing-up: 6 clients whose private data come from built-in behaviour policies
# of different quality (2 expert swing-up controllers, 2 degraded ones, 2 uniform random).
# Normalized score: 0 = the random behaviour's return, 100 = the expert's.
name: pendulum-fedora
task: pendulum
algorithm: fedora
client_mix: {expert: 2, degraded: 2, random: 2}
transitions_per_client: 2000
rounds: 30
local_epochs: 20
eval_every: 1
eval_episodes: 10
final_eval_episodes: 20
