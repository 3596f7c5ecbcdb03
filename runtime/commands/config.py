"""``rhex-servo config ACTION``: the files generated from the configuration schema, and a configuration checked.

    rhex-servo config defaults   the defaults as commented TOML  (> runtime/defaults/robot.toml)
    rhex-servo config docs       the reference, a table per section  (> docs/config.md)
    rhex-servo config show [--config FILE] [--set section.field=value ...]
                                 the configuration these layers give, validated, as commented TOML

Everything printed comes from the schema in runtime/config.py. Exit 0, or 2 with the message on stderr when
the configuration of ``show`` is refused (the same message every process would give).
"""

from __future__ import annotations

import argparse
import sys

from runtime.config import (
    ConfigError,
    add_config_arguments,
    config_from_args,
    config_toml,
    defaults_toml,
    docs_markdown,
)

EXIT_CONFIG = 2


def configure(parser: argparse.ArgumentParser) -> None:
    actions = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    actions.add_parser("defaults", help="print the defaults as commented TOML (runtime/defaults/robot.toml)")
    actions.add_parser("docs", help="print the configuration reference as Markdown (docs/config.md)")
    show = actions.add_parser("show", help="print the configuration --config and --set give, validated")
    add_config_arguments(show)


def run(args: argparse.Namespace) -> int:
    if args.action == "defaults":
        sys.stdout.write(defaults_toml())
    elif args.action == "docs":
        sys.stdout.write(docs_markdown())
    else:
        try:
            cfg = config_from_args(args)
        except ConfigError as e:
            print(f"rhex-servo config: {e}", file=sys.stderr)
            return EXIT_CONFIG
        layers = ["defaults", *([args.config] if args.config else []), *(f"--set {o}" for o in args.overrides)]
        sys.stdout.write(config_toml(cfg, header=(f"# rhex-servo configuration: {' < '.join(layers)}",)))
    return 0
