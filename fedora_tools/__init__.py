"""Reproduction tooling, apart from what a client needs at run time: training the MuJoCo behaviour policies.

Used by ``fedora data train-behaviour`` and ``fedora data export-behaviour``; needs the ``train`` extra.
"""
