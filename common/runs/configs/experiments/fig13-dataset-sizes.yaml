# Paper Fig. 13: Hopper, 10 clients of unequal size (expert and medium clients of 4000, 5000, 6000, 7000 and
# 8000 transitions) against the equal-size setting. The unequal partition is built once with
#   fedora data build Hopper-v5 --spec expert=5,medium=5 --size 4000,5000,6000,7000,8000,4000,5000,6000,7000,8000 \
#     --out partitions/hopper-unequal
# and named by partition_dir (|D_i| then comes from each client's file).
name: fig13-dataset-sizes
base: hopper-expert-medium
cells:
  - {name: fedora equal 5000, set: {}}
  - {name: fedora unequal 4000-8000, set: {partition_dir: partitions/hopper-unequal}}
grid:
  seed: [0, 1, 2, 3]
note: Paper setting; not run here in full.
