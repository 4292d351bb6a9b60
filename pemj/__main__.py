"""``python -m pemj`` is the same as the ``pemj`` console script."""

from pemj.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
