import pytest

from tdcr_core.doc_markers import write_marked


def test_only_the_text_between_the_markers_is_replaced(tmp_path):
    doc = tmp_path / "doc.md"
    doc.write_text("before\n<!-- sweep:delay:begin -->\nold\nlines\n<!-- sweep:delay:end -->\nafter\n"
                   "<!-- other:begin -->\nkept\n<!-- other:end -->\n")
    write_marked(doc, "sweep:delay", "| a |\n|---|")
    assert doc.read_text() == ("before\n<!-- sweep:delay:begin -->\n| a |\n|---|\n<!-- sweep:delay:end -->\nafter\n"
                               "<!-- other:begin -->\nkept\n<!-- other:end -->\n")
    with pytest.raises(ValueError, match=r"doc\.md: no <!-- sweep:other:begin --> \.\.\. <!-- sweep:other:end -->"):
        write_marked(doc, "sweep:other", "text")
    assert "kept" in doc.read_text()
