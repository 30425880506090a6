"""Evaluation: every run of an output folder, learned or baseline, as its controllers and their curves
(``run_models``), and a run folder's predictions, errors and surface from its controller (``run_outputs``); the
error statistic g and the stride-boundary jumps (``metrics``), uncertainty over seeds
(``statistics``), failed seeds (``failures``, ``convergence``), the runs an output folder holds (``runs_found``) in
the tables' row order (``row_order``), E per seed (``e_statistic``), the paper's tables T3-T8 (``paper_tables``),
the comparisons (``comparisons``) and the claims check (``claims``), T9 (``continuity_tables``), LOSO
(``loso_tables``), T10 (``personal_tables``), and every table of one report built once (``study_tables``).

Takes in: a run's controller, predictions against ``Targets``, and the run folders' ``controller.npz``,
``errors*.csv``, ``continuity.csv`` and LOSO files. Gives out: the run folders' tables, tidy tables (DataFrames,
and CSV/Markdown under tables/) and verdicts.
"""
