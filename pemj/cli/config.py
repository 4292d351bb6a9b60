"""``pemj config``: the resolved configuration."""

from __future__ import annotations

import argparse

from pemj.cli.registry import _command


@_command("config")
def _cmd_config(args: argparse.Namespace) -> int:
    from pemj.common.config import build_config, describe_config, value_origins

    config = build_config(args.config, args.sets)
    print(describe_config(config, [*args.config, *(f"--set {item}" for item in args.sets)],
                          value_origins(args.config, args.sets)), end="")
    return 0
