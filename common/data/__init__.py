"""The data layer: transition datasets, their file formats (npz, Minari, D4RL HDF5) and client partitions.

Imports only :mod:`common.files`; nothing here knows about tasks, learners or Flower.
"""
