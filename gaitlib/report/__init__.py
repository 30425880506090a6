"""The report: figures F2-F7 and the LOSO figure (``plots``), the HTML pages (``html``) and the results summary
written by the code (``results``).

Takes in: an output folder's runs and the evaluation stage's tables. Gives out: figures/, reports/index.html with
every executed notebook rendered, and tables/results.md (copied into the README by `make study`).
"""

from .html import build_reports, write_report_files
from .results import include_results, results_markdown, write_results_summary

__all__ = ["build_reports", "write_report_files", "include_results", "results_markdown", "write_results_summary"]
