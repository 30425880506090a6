"""Experiments beside the study, on top of it: the benchmark (``bench``, its measurements in ``bench_measures``:
plain ``model.fit`` against the fast path, Keras against the NumPy controller) and how the training recipe's
thresholds were chosen (``recipe_choice``). No notebook and no batch job imports them, so no result of the
study depends on their code.

Takes in: the params, and the synthetic stand-in (or an output folder's preprocessed targets). Gives out:
``<output-dir>/bench/bench.csv`` and ``bench.md``; ``recipe_choice.csv`` (copied to docs/ by hand).
"""
