"""The runs layer: config, datasets on first use, the server's side of a round, recording, evaluation,
baselines and the benchmark.

Imports every layer below it (files, data, algorithm, tasks); nothing here imports Flower.
"""
