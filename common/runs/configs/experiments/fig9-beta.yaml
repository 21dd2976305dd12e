# Paper Fig. 9(a): FEDORA's temperature beta (actor and critic alike) on the 10-client Hopper setting.
# beta = 0 is uniform weighting; large beta tends to the best client alone. Values chosen here.
name: fig9-beta
base: hopper-expert-medium
cells:
  - {name: beta=0, set: {actor_temperature: 0.0, critic_temperature: 0.0}}
  - {name: beta=0.01, set: {actor_temperature: 0.01, critic_temperature: 0.01}}
  - {name: beta=0.1, set: {actor_temperature: 0.1, critic_temperature: 0.1}}
  - {name: beta=1, set: {actor_temperature: 1.0, critic_temperature: 1.0}}
grid:
  seed: [0, 1, 2, 3]
note: Paper setting (750 rounds); not run here in full.
