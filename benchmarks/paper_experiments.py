"""The CHESS paper's experiments (section IV) side by side with its baselines and a peer tool.

    python benchmarks/paper_experiments.py [--runs 20] [--quick] [--only noise delay ...] [--jobs 2 | --scheduler ADDR]
    station bench ...                                  (the same, through the station command)

Methods: chess, refined, chess-linear, batch, ethz, true-offset, chess-true, chess-linear-true. Experiments:
noise, delay, interval (figs. 5-7), delay-error (fig. 8), fast, realistic, real (the ETH recordings, --data DIR)
and speed. Results go to a markdown document (--doc docs/benchmarks.md) and PNG figures. The experiments are the
installed package's (station.bench, described there); this script is its command line from a checkout.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from common.errors import HandEyeError  # noqa: E402
from station.bench import options  # noqa: E402


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    options.add_arguments(parser)
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s")
    try:
        print(options.run(args, options.command_line("python benchmarks/paper_experiments.py", argv)))
    except HandEyeError as exc:
        print(f"paper_experiments.py: error: {exc}", file=sys.stderr)
        return exc.exit_code
    return 0


if __name__ == "__main__":
    sys.exit(main())
