# Paper Fig. 8 (appendix): the local decay ablated on Walker2d, in Fig. 7's setting (10 clients, 5 expert + 5
# medium of the TQC behaviour data, all 10 every round), 4 seeds: FEDORA with and without the decay.
name: fig8-walker2d-decay
base: hopper-expert-medium
set: {task: walker2d}
cells:
  - {name: fedora, set: {algorithm: fedora}}
  - {name: fedora -decay, set: {algorithm: fedora, local_decay: false}}
grid:
  seed: [0, 1, 2, 3]
note: >
  Paper setting; not run here. The two cells' local objectives differ in the decay, so they train apart:
  --together 4 trains each cell's four seeds as one group. By walker2d-200's rate on the 2-core AMD EPYC with AVX512-BF16 (about
  20 s a round for two seeds together at 1 thread, beside a second such process), a group of four seeds takes
  about 40 s a round: about 8 h for a cell's 750 rounds.
