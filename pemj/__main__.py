"""``python -m pemj`` is the same as the ``pemj`` console script."""

from pemj.cli import run_console

if __name__ == "__main__":
    run_console()
