"""`python -m sim ...`: the `testbed` command (`sim.cli.main`)."""

from sim.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
