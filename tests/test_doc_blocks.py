"""The one writer of the blocks code writes into the docs (gaitlib.common.doc_blocks)."""

import pytest

from gaitlib.common.doc_blocks import replace_between, without_tmp_paths, write_between

BEGIN, END = "<!-- x:begin -->", "<!-- x:end -->"


def test_only_the_block_is_replaced(tmp_path):
    page = tmp_path / "page.md"
    page.write_text(f"head\n{BEGIN}\nold\n{END}\ntail {BEGIN}?\n")
    write_between(page, BEGIN, END, "\nnew\n")
    assert page.read_text() == f"head\n{BEGIN}\nnew\n{END}\ntail {BEGIN}?\n"
    assert [p.name for p in tmp_path.iterdir()] == ["page.md"]  # no scratch file left


@pytest.mark.parametrize("text", ["no markers", f"{BEGIN} only", f"{END} before {BEGIN}"])
def test_a_page_without_its_block_is_refused_and_left_as_it_was(tmp_path, text):
    page = tmp_path / "page.md"
    page.write_text(text)
    with pytest.raises(ValueError, match="page.md: no <!-- x:begin --> ... <!-- x:end --> block"):
        write_between(page, BEGIN, END, "new")
    assert page.read_text() == text
    with pytest.raises(ValueError, match="the page"):
        replace_between(text, BEGIN, END, "new")


def test_temporary_folders_are_shown_as_tmp_and_file_names_kept():
    text = ("error: /tmp/pytest-of-root/pytest-24/test_a_truncated_mat0/InclineExperiment.mat: cannot list; "
            "`/tmp/tmpab12/cycles.parquet` and /work/main/docs stay; "
            "/tmp/pytest-of-root/pytest-24/popen-gw1/test_a_params_file0/params/faulty.yaml under xdist")
    assert without_tmp_paths(text) == ("error: <tmp>/InclineExperiment.mat: cannot list; `<tmp>/cycles.parquet` "
                                       "and /work/main/docs stay; <tmp>/params/faulty.yaml under xdist")
