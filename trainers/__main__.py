"""``python -m trainers`` — the ``rmp-vices`` command (trainers/cli.py)."""

from trainers.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
