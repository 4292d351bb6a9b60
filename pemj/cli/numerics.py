"""``pemj numerics``: the environment that pins the libraries' kernels."""

from __future__ import annotations

import argparse

from pemj.cli.registry import _command


@_command("numerics")
def _cmd_numerics(args: argparse.Namespace) -> int:
    from pemj.common.numerics import shell_exports

    print("\n".join(shell_exports()))
    return 0
