# Paper Fig. 7 on the 10-client Hopper setting (5 expert + 5 medium, TQC data), reduced to 150 rounds and 2
# seeds: (a) FEDORA built up from Fed-A one component at a time; (b) one component removed at a time. The cells
# are fig7-ablations.yaml's.
name: fig7-ablations-reduced
base: hopper-expert-medium
set: {rounds: 150, eval_every: 10}
cells:
  - {name: fed-a, set: {algorithm: fed-a}}
  - {name: +weighted-actor, set: {algorithm: fed-a, weighting: fedora}}
  - {name: +optimistic-critic, set: {algorithm: fed-a, weighting: fedora, federate_critic: true, optimistic_critic: true}}
  - {name: +proximal, set: {algorithm: fed-a, weighting: fedora, federate_critic: true, optimistic_critic: true,
                            federated_proximal: 1.0, previous_proximal: 1.0}}
  - {name: +decay (fedora), set: {algorithm: fedora}}
  - {name: fedora -weighted-actor, set: {algorithm: fedora, weighting: dataset-size}}
  - {name: fedora -optimistic-critic, set: {algorithm: fedora, optimistic_critic: false}}
  - {name: fedora -proximal, set: {algorithm: fedora, federated_proximal: 0.0, previous_proximal: 0.0}}
  - {name: fedora -decay, set: {algorithm: fedora, local_decay: false}}
grid:
  seed: [0, 1]
note: >
  Reduced from fig7-ablations (750 rounds, 4 seeds) to 150 rounds and 2 seeds, to say which of FEDORA's
  components helps or hurts on this data; the paper's hyper-parameters, at the default precision (bf16 where
  the host computes it natively). The server's weighting is not part of the local objective, so with
  --together 4 the 18 runs train as 6 groups: fed-a with +weighted-actor, +proximal with fedora -decay, fedora
  with fedora -weighted-actor, and the other three cells' seeds on their own. +proximal and fedora -decay are
  one config reached from the two ends (every component but the decay), so trained together their numbers
  agree: a check that the two routes set the same flags, not a second result.
