"""The study's orchestration, on top of every stage: what the notebooks run (``preprocessing``, ``training``: a
seed's folder reused when ``seed_reuse`` says so, ``baseline_runs``, ``generalization``: leave one subject out,
``personalization``: inside its folds), and the batch of papermill jobs: its command line (``batch``), its jobs
(``job_plan``), their order and expected cost (``schedule``), the ETA (``eta``), which of them rerun and why
(``stamps``), and their runner (``runner``) on local processes or a Dask cluster (``cluster``).

Takes in: params, a data file and an output folder. Gives out: the whole study's run folders, stamps and report.
"""
