"""``python -m gaitlib.bench``: the benchmarks (``gaitlib.experiments.bench``)."""

from gaitlib.experiments.bench import main

if __name__ == "__main__":
    raise SystemExit(main())
