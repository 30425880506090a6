"""The study's orchestration, on top of every stage: the notebooks' entry points (``experiment``: preprocess,
``train_run``), leave one subject out (``generalization``), the batch of papermill jobs (``batch``) on local
processes or a Dask cluster (``cluster``), and the benchmarks (``bench``).

Takes in: params, a data file and an output folder. Gives out: the whole study's run folders, stamps and report.
"""
