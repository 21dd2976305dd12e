"""matplotlib's pyplot on the Agg backend (files only, never a window), imported when a figure is first drawn.

Importing pyplot is seconds of every command's start-up (6 s of `fedora --help` here, under load), and most
processes never draw: a ClientApp, the client worker, `fedora data`, `fedora tasks`.
"""

from __future__ import annotations

from types import ModuleType


def pyplot() -> ModuleType:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    return plt
