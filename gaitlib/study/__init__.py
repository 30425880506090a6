"""The study's orchestration, on top of every stage: what the notebooks run (``preprocessing``, ``training``,
``baseline_runs``, ``generalization``: leave one subject out), the batch of papermill jobs (``batch``) on local
processes or a Dask cluster (``cluster``), and the benchmarks (``bench``).

Takes in: params, a data file and an output folder. Gives out: the whole study's run folders, stamps and report.
"""
