# Paper Fig. 7: ablations on the 10-client Hopper setting (Fig. 1), 4 seeds. (a) FEDORA built up from Fed-A
# one component at a time; (b) one component removed from FEDORA at a time.
name: fig7-ablations
base: hopper-expert-medium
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
  seed: [0, 1, 2, 3]
note: Paper setting; not run here in full.
