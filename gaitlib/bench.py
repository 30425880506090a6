"""``python -m gaitlib.bench``: the benchmarks (``gaitlib.study.bench``)."""

from gaitlib.study.bench import main

if __name__ == "__main__":
    raise SystemExit(main())
