"""``python -m gaitlib.batch``: the whole study as papermill jobs (``gaitlib.study.batch``)."""

from gaitlib.study.batch import main

if __name__ == "__main__":
    raise SystemExit(main())
