"""The explorer under load (the bench's soak, ``gaitlib.experiments.bench_soak``): slider moves through its Python
API on the reference study; every redraw answers, memory does not grow, redraws do not slow down. The bench runs
1,000 moves; here 200, which is enough to see a leak of a figure or an image per redraw. The slowdown is judged
in CPU time: another fault runs beside this one, and its load comes and goes."""

from __future__ import annotations

from .conftest import record


def test_the_explorer_soak(reference):
    from gaitlib.experiments.bench_soak import measure, section

    soak = measure(reference, moves=200)
    row = soak.iloc[0]
    assert row.moves == row.answered == 200
    assert row.rss_growth_mb < 10, row.to_dict()  # a PNG or a figure kept per redraw would grow it by far more
    assert row.last_to_first_cpu < 2, row.to_dict()
    assert "200 slider moves on GRU (proposed), case 1" in "\n".join(section(soak))
    record("load: 200 slider moves through the explorer's Python API (the bench: 1,000)",
           f"{int(row.answered)} of 200 redraws answered; memory {row.rss_before_mb:.0f} MB before, "
           f"{row.rss_growth_mb:+.1f} MB after; the last 100 redraws' median / the first 100's: "
           f"{row.last_to_first_cpu:.2f} in CPU time ({row.last_to_first:.2f} in wall time)",
           "a live view that keeps answering", "n/a (nothing written)")
