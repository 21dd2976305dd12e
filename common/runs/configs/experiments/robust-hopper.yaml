# Issue 30 on the Hopper 10-client configuration (5 expert + 5 medium): one and three attackers of each
# kind against no defence and each robust aggregation, next to the clean run. Attackers: experts
# client-004; client-002..004.
name: robust-hopper
base: hopper-expert-medium
set: {trim_fraction: 0.3}
cells:
  - {name: clean, set: {}}
  - {name: scale-1, set: {attack: scale, attack_clients: [4]}}
  - {name: scale-3, set: {attack: scale, attack_clients: [2, 3, 4]}}
  - {name: sign-flip-1, set: {attack: sign-flip, attack_clients: [4]}}
  - {name: sign-flip-3, set: {attack: sign-flip, attack_clients: [2, 3, 4]}}
  - {name: random-1, set: {attack: random, attack_clients: [4]}}
  - {name: random-3, set: {attack: random, attack_clients: [2, 3, 4]}}
  - {name: inflated-j-1, set: {attack_policy_value: 1000.0, attack_clients: [4]}}
  - {name: inflated-j-3, set: {attack_policy_value: 1000.0, attack_clients: [2, 3, 4]}}
grid:
  robust_aggregation: [none, norm-clip, trimmed-mean, median]
  seed: [0, 1]
note: >
  Not run here: 72 Hopper runs of 750 rounds (fig1-hopper's budget, about 3 h a run on 2 cores); reduce
  rounds with --set for a first look. trim_fraction 0.3 cuts 3 of 10 per tail, so three attackers are
  within the cut.
