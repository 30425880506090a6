"""Evaluation: the error statistic g and the stride-boundary jumps (``metrics``), uncertainty over seeds
(``statistics``), failed seeds (``failures``), the paper's tables T3-T9 and LOSO (``tables``), and the claims
check (``claims``).

Takes in: predictions against ``Targets``, and the run folders' ``errors*.csv``, ``continuity.csv`` and LOSO
files. Gives out: tidy tables (DataFrames, and CSV/Markdown under tables/) and verdicts.
"""
