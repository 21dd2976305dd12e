# TurtleBot waypoint navigation (the paper's appendix "Simulator Design"): 20 clients, 5 per behaviour,
# 300 transitions each; FEDORA with the paper's hyper-parameters (the ExperimentConfig defaults).
# Normalized score: 0 = the collides behaviour's return, 100 = the expert's.
name: turtlebot-fedora
task: turtlebot
algorithm: fedora
client_mix: {collides: 5, fixed-avoid: 5, partial-avoid: 5, expert: 5}
transitions_per_client: 300
local_epochs: 20  # K = 20 * floor(300 / 256) = 20 local steps a round
# 40 rounds = 800 local steps per client, chosen to fit the 10-minute Flower budget on 2 CPU cores.
# With Δt = 0.5 s, seeds 0 and 1 get past the early wandering phase by round ~35 (success 1.00, collision
# 0.00 at round 40). Seed 2 does NOT (0.65 / 0.35 at round 40): 40 rounds is on the edge, not robust.
rounds: 40
eval_every: 5
eval_episodes: 20
final_eval_episodes: 20
seed: 0
