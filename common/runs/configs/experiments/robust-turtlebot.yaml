# Issue 30: one and three attackers of each kind (update x10, sign-flipped, random of the honest norm,
# J_i = 1000) against no defence and each robust aggregation, next to the clean run (each defence's cost).
# TurtleBot default: 20 clients; the attackers are expert clients (client-019; client-017..019).
name: robust-turtlebot
base: turtlebot
set: {rounds: 50, trim_fraction: 0.2, precision: fp32}
cells:
  - {name: clean, set: {}}
  - {name: scale-1, set: {attack: scale, attack_clients: [19]}}
  - {name: scale-3, set: {attack: scale, attack_clients: [17, 18, 19]}}
  - {name: sign-flip-1, set: {attack: sign-flip, attack_clients: [19]}}
  - {name: sign-flip-3, set: {attack: sign-flip, attack_clients: [17, 18, 19]}}
  - {name: random-1, set: {attack: random, attack_clients: [19]}}
  - {name: random-3, set: {attack: random, attack_clients: [17, 18, 19]}}
  - {name: inflated-j-1, set: {attack_policy_value: 1000.0, attack_clients: [19]}}
  - {name: inflated-j-3, set: {attack_policy_value: 1000.0, attack_clients: [17, 18, 19]}}
grid:
  robust_aggregation: [none, norm-clip, trimmed-mean, median]
  seed: [0, 1]
note: >
  9 cells x 4 rules x 2 seeds = 72 TurtleBot runs of 50 rounds, half of fig5-turtlebot's 100: there, clean
  FEDORA's mean score was 81 at round 40, 84 at 50 and 92 at 100, so 50 rounds show what an attack and a
  defence do to a federation that has converged, at half the cost. The runs share a model and an objective:
  --together trains them as one computation: run it with --together 12, so that each group of 12 finishes
  within a sitting (on the AMD EPYC a group took 47 s a round with 2 threads alone, 85-92 s with 1 thread
  beside another grid: 40-75 min for 50 rounds). trim_fraction 0.2 cuts 4 of 20 per tail, so three attackers
  are within the cut.
