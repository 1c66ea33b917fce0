"""``companion`` command line: one sub-command per job, each in its own module.

Sub-commands are registered lazily so that ``companion run`` never imports the training stack.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

# name -> (module, help). Each module defines ``add_arguments(parser)`` and ``run(args) -> int``.
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "design": ("companion.cli.design", "design M, Q, L and print the design report"),
    "identify": ("companion.cli.identify", "identify P̂ from flight logs and write a design file"),
    "run": ("companion.cli.run", "run the companion daemon"),
    "payload": ("companion.cli.payload", "show or confirm the persisted payload state"),
    "dataset": ("companion.cli.dataset", "fly or read the drop dataset"),
    "train": ("companion.cli.train", "train the disturbance predictor (needs torch)"),
    "precompute": ("companion.cli.precompute", "fill the learning-signal cache"),
    "learn": ("companion.cli.learn", "fit predictor and learning signals to logged drops"),
    "report": ("companion.cli.report", "print drop metrics and plots from an MCAP log"),
    "bench": ("companion.bench.hot_path", "measure the daemon's hot path over the SITL"),
    "experiment": ("companion.cli.experiment", "reproduce the paper's section 4 experiment"),
}


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="companion", description=__doc__)
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True)
    args_list = list(sys.argv[1:] if argv is None else argv)
    wanted = next((a for a in args_list if a in SUBCOMMANDS), None)
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text)
        if name == wanted:
            module = importlib.import_module(module_name)
            module.add_arguments(p)
            p.set_defaults(_module=module)
    args = parser.parse_args(args_list)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    return int(args._module.run(args))


if __name__ == "__main__":
    sys.exit(main())
