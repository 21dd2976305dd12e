# TurtleBot waypoint navigation (the paper's appendix "Simulator Design"): 20 clients, 5 per behaviour,
# 300 transitions each; FEDORA with the paper's hyper-parameters. These are the ExperimentConfig defaults:
# `fedora run` with no arguments runs exactly this.
# Normalized score: 0 = the collides behaviour's return, 100 = the expert's.
name: turtlebot-fedora
task: turtlebot
algorithm: fedora
client_mix: {collides: 5, fixed-avoid: 5, partial-avoid: 5, expert: 5}
transitions_per_client: 300
local_epochs: 20  # K = 20 * floor(300 / 256) = 20 local steps a round
# 60 rounds = 1200 local steps per client: about 6 minutes through Flower's simulation on 2 CPU cores.
rounds: 60
eval_every: 5
eval_episodes: 20
final_eval_episodes: 20
seed: 0
