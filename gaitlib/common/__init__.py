"""What every stage reads: the study's params (``config``) and their checks (``validation``), provenance digests,
the run-folder layout with its atomic writers (``runs``), the output folder's lock (``locks``), what a training
process's environment holds (``threads``, ``cpu_pins``, ``xla_cache``, put together by ``training_env``), Dask
connections (``dask_client``), ending child processes (``processes``), and the blocks of docs written by code
(``doc_blocks``).

Takes in: the YAML files under ``params/`` and an output folder's paths. Gives out: ``Study``, tasks, cases and
profiles, checked settings, digests, and where each result lives. Imports nothing else of ``gaitlib``.
"""
