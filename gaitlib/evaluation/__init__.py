"""Evaluation: the error statistic g and the stride-boundary jumps (``metrics``), uncertainty over seeds
(``statistics``), failed seeds (``failures``, ``convergence``), the runs an output folder holds (``runs_found``) in
the tables' row order (``row_order``), E per seed (``e_statistic``), the paper's tables T3-T8 (``paper_tables``),
the comparisons (``comparisons``) and the claims check (``claims``), T9 (``continuity_tables``), LOSO
(``loso_tables``), T10 (``personal_tables``), and every table of one report built once (``study_tables``).

Takes in: predictions against ``Targets``, and the run folders' ``errors*.csv``, ``continuity.csv`` and LOSO
files. Gives out: tidy tables (DataFrames, and CSV/Markdown under tables/) and verdicts.
"""
