# Issue 30 on the Hopper 10-client configuration (5 expert + 5 medium): one and three attackers of each
# kind against no defence and each robust aggregation, next to the clean run. Attackers: experts
# client-004; client-002..004.
name: robust-hopper
base: hopper-expert-medium
set: {rounds: 20, eval_every: 5, trim_fraction: 0.3, precision: fp32}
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
  72 Hopper runs of 20 rounds (fig1-hopper's 750 would be about 3 h a run on 2 cores): a first look at what an
  attack and a defence do, beside a clean run of the same horizon (clean FEDORA scored 38-49 at rounds 10-20
  in fig1-hopper-reduced). A 10-client batched round takes 12.4-14.7 s on the quiet 2-core Intel kind (fp32),
  so the grid is about 5 h there. On the AMD EPYC kind, run the seeds as two processes (--seeds 0, --seeds 1)
  side by side at 1 thread each, with --together 4: a group of 4 took 92-100 s a round on 2026-12-24 (32 min for
  20 rounds; 160-350 s a round on earlier days beside other work); one run at a time in each process (no
  --together) took 21-28 s a round, the same throughput in smaller pieces. trim_fraction 0.3 cuts 3 of 10 per
  tail, so three attackers are within the cut.
