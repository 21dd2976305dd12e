"""The algorithm layer: networks, packing, the FEDORA learner, the client report and the server's weights.

Pure torch and numpy; nothing here knows about tasks, files, configs or Flower.
"""
