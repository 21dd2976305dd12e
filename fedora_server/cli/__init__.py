"""The ``fedora`` console script: the project's one command-line front end, one module per command group.

fedora run [CONFIG] [--set key=value ...] [--processes]        the main job (run.py)
fedora experiment EXPERIMENT.yaml [--seeds 0,1] [--only CELL]  a grid of runs, then its report (experiment.py)
fedora report RUN_OR_EXPERIMENT_DIR ... [--out DIR]            tables and figures from finished runs (experiment.py)
fedora bench [--clients N] [--engine E] [--precision P] [--json]  local-update steps/s (measure.py)
fedora behaviours [TASK]                                       behaviour policies' own returns (measure.py)
fedora trajectories RUN_DIR ... [--out PNG]                    paths of several runs' final policies (measure.py)
fedora data train-behaviour|export-behaviour|build|inspect     MuJoCo behaviour policies and datasets (data.py)
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import traceback
from importlib.metadata import PackageNotFoundError, version

from fedora_server.cli import data, experiment, measure, run

COMMAND_GROUPS = (run, experiment, measure, data)


def package_version() -> str:
    try:
        return version("fedora-flower")
    except PackageNotFoundError:  # a source tree that was never installed
        return "unknown (not installed)"


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser; each command group adds its commands, each carrying ``args.handler``."""
    parser = argparse.ArgumentParser(prog="fedora", description="FEDORA federated offline RL on Flower")
    parser.add_argument("--version", action="version", version=f"fedora {package_version()}")
    parser.add_argument("--debug", action="store_true", help="print the traceback of an expected failure too")
    commands = parser.add_subparsers(dest="command", required=True)
    for group in COMMAND_GROUPS:
        group.add_commands(commands)
    return parser


def main(argv: list[str] | None = None) -> int:
    # SIGTERM and SIGHUP (the terminal closed) unwind like Ctrl-C, so the launcher's cleanup stops every process
    # it started; after a SIGKILL its reaper does (fedora_server/reaper.py).
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    signal.signal(signal.SIGHUP, lambda *_: sys.exit(129))
    args = build_parser().parse_args(argv)
    try:
        return args.handler(args)
    except run.EXPECTED_ERRORS as error:
        if args.debug:
            traceback.print_exc()
        print(f"fedora: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("fedora: interrupted; every process this command started has been stopped", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader left early (``fedora experiment X --list | head``): stop quietly, as Unix tools do, and keep
        # the interpreter's exit-time flush from failing on the closed pipe.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
