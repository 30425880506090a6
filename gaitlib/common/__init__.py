"""What every stage reads: the study's params (``config``) and their checks (``validation``), provenance digests,
the run-folder layout with its atomic writers (``runs``), the output folder's lock (``locks``), and child
processes (``processes``).

Takes in: the YAML files under ``params/`` and an output folder's paths. Gives out: ``Study``, tasks, cases and
profiles, checked settings, digests, and where each result lives. Imports nothing else of ``gaitlib``.
"""
