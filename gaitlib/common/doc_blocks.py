"""Text that code writes into a page between two markers: the one way every written block of the docs is replaced."""

from __future__ import annotations

import re
from pathlib import Path

from .runs import write_atomic

# A temporary folder: pytest's (/tmp/pytest-of-<user>/pytest-<n>/<test>, under xdist .../pytest-<n>/popen-gw<k>/<test>)
# or another one directly under /tmp; what lies inside it (a file's name) is kept.
TMP_PATH = re.compile(r"(?:/private)?/tmp(?:/pytest-of-[^/\s]+/pytest-\d+(?:/popen-gw\d+)?/[^/\s|`'\")]+"
                      r"|/[^/\s|`'\")]+)")


def replace_between(text: str, begin: str, end: str, body: str, where: str = "the page") -> str:
    """``text`` with what lies between ``begin`` and ``end`` replaced by ``body``; ValueError naming ``where`` and
    the markers when either is missing."""
    if begin not in text or end not in text.split(begin, 1)[1]:
        raise ValueError(f"{where}: no {begin} ... {end} block to write into")
    head, rest = text.split(begin, 1)
    return f"{head}{begin}{body}{end}{rest.split(end, 1)[1]}"


def write_between(page: Path | str, begin: str, end: str, body: str) -> Path:
    """Replace the block between ``begin`` and ``end`` of the file ``page`` by ``body``, atomically
    (``runs.write_atomic``): a failure leaves the page as it was."""
    page = Path(page)
    text = replace_between(page.read_text(), begin, end, body, where=str(page))
    return write_atomic(page, lambda tmp: Path(tmp).write_text(text))


def without_tmp_paths(text: str) -> str:
    """``text`` with every temporary folder shown as ``<tmp>`` (``<tmp>/cycles.parquet``): a written table names no
    machine's scratch."""
    return TMP_PATH.sub("<tmp>", text)
