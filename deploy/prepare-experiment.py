#!/usr/bin/env python3
"""Write an experiment's resolved config.yaml for `submit-run.sh --config`, and build its client datasets.

For trying a deployment with the built-in tasks: the partition (client_000.npz, ...) is built
from the config's ``client_mix``, so each file can be copied to its client's host; real clients
bring their own ``.npz`` instead. Run it where the ServerApp runs (the SuperLink host, or the
serverapp container), since the config records ``data_dir`` as a path on that host.

    python deploy/prepare-experiment.py --out /srv/fedora [configs/pendulum.yaml] [--set rounds=5 ...]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # run from a checkout without installing


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("config", nargs="?", help="experiment YAML (default: the embedded default)")
    parser.add_argument("--out", type=Path, required=True, help="directory for config.yaml (and data/ by default)")
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config field (repeatable); data_dir defaults to OUT/data, output_dir to OUT/runs",
    )
    args = parser.parse_args(argv)

    from common.data.partitions import client_dataset_path, client_name
    from common.runs.config import ConfigError, load_config
    from common.runs.datasets import ensure_partition, reference_returns
    from common.runs.recorder import write_resolved_config

    out = args.out.expanduser().resolve()
    overrides = list(args.overrides)
    given = {item.split("=", 1)[0].strip() for item in overrides}
    for field, default in (("data_dir", out / "data"), ("output_dir", out / "runs")):
        if field not in given:
            overrides.append(f"{field}={default}")
    try:
        config = load_config(args.config, overrides)
    except ConfigError as error:
        print(f"prepare-experiment: {error}", file=sys.stderr)
        return 2
    partition = ensure_partition(config, progress=lambda line: print(line, file=sys.stderr))
    reference_returns(config)  # measured once now rather than inside the first round
    write_resolved_config(out, config)
    print(f"config: {out / 'config.yaml'} ({config.num_clients} clients: start that many SuperNodes)")
    for index in range(config.num_clients):
        print(f"{client_name(index)}: {client_dataset_path(partition, index)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
