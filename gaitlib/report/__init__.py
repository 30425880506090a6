"""The report: the figures (drawn by ``figures``, which the stage notebooks use too, and ``report_figures``; chosen,
captioned and saved by ``figure_files``), the HTML pages (``html``) and the results summary written by the code
(``results``).

Takes in: an output folder's runs and the evaluation stage's tables (``StudyTables``). Gives out: figures/,
reports/index.html with every executed notebook rendered, and tables/results.md (copied into the README by
`make study`). Import from the modules: this face imports nothing, so what only draws a figure does not
depend on the HTML code.
"""
