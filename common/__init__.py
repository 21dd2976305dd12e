"""Everything both sides of the federation share; pure Python and torch, no Flower.

Layers, each importing only those above it in this list:

    files, seeds   atomic writes; every seed a run derives
    data           transition datasets, their file formats, client partitions
    algorithm      networks, packing, the FEDORA learner, the client report, aggregation
    tasks          one Task interface; TurtleBot, Pendulum and the MuJoCo tasks behind it
    runs           config, first-use datasets, the server's round, recording, evaluation, baselines
"""
