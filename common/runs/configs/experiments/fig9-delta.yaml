# Paper Fig. 9(b): FEDORA's local-loss decay delta on the 10-client Hopper setting, 750 rounds. delta = 1
# never decays. Values chosen here.
name: fig9-delta
base: hopper-expert-medium
grid:
  decay_rate: [0.99, 0.995, 0.999, 1.0]
  seed: [0, 1, 2, 3]
note: Paper setting; not run here in full.
