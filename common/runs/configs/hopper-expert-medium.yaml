# The paper's 10-client Hopper setting (appendix "Effect of the decay parameter" / Fig. "why"): 5 clients hold
# expert data, 5 medium data, |D_i| = 5000 each, all 10 take part in every round, 20 local epochs a round
# (K = 20 * floor(5000 / 256) = 380 local steps). Data: whole episodes of the committed behaviour policies
# (behaviours/Hopper-v5/), built on first use into $MINARI_DATASETS_PATH (level datasets, Minari format) and
# the partition cache ($FEDORA_DATA_DIR). Normalized score: 0 = uniform random actions, 100 = the committed
# expert (the references in behaviours/Hopper-v5/{random,expert}.json).
# The paper runs 750 rounds; on a 2-core CPU a round takes 13-15 s in Flower's simulation (docs/performance.md),
# so try `--set rounds=20` first, or `--set engine=batched` for sweeps on one machine.
name: hopper-expert-medium-fedora
task: hopper
algorithm: fedora
client_mix: {expert: 5, medium: 5}
transitions_per_client: 5000
local_epochs: 20
rounds: 750
eval_every: 10
eval_episodes: 10
final_eval_episodes: 10
seed: 0
