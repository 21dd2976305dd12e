# Paper Fig. 16: the 10-client Hopper setting, 750 rounds; FEDORA against FEDORA with the weights from each
# dataset's mean reward (fedora-ravg) and its min-max normalization (fedora-rc).
name: fig16-weightings
base: hopper-expert-medium
grid:
  algorithm: [fedora, fedora-ravg, fedora-rc]
  seed: [0, 1, 2, 3]
note: Paper setting; not run here in full.
