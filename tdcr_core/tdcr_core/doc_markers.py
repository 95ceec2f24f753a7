"""The generated parts of the docs: what stands between <!-- NAME:begin --> and <!-- NAME:end -->.

Every figure of a doc is written by the command that measures it; such a command writes its
tables between its markers and leaves the prose around them as it is.
"""

import re
from pathlib import Path


def _marked(name: str) -> tuple[str, str, re.Pattern]:
    """The begin and end markers of `name` and the pattern of them with what stands between."""
    begin, end = f"<!-- {name}:begin -->", f"<!-- {name}:end -->"
    return begin, end, re.compile(re.escape(begin) + r"\n.*?" + re.escape(end), re.S)


def check_marked(doc: str | Path, names) -> None:
    """ValueError (naming the file and the first markers missing) unless `doc` has the markers of
    every name: a command checks before it measures what it will write."""
    content = Path(doc).read_text()
    for name in names:
        begin, end, marked = _marked(name)
        if not marked.search(content):
            raise ValueError(f"{doc}: no {begin} ... {end} markers")


def write_marked(doc: str | Path, name: str, text: str) -> None:
    """Replace what stands between the markers `name` in `doc` with `text`; ValueError (naming
    the file and the markers) where `doc` has no such markers."""
    check_marked(doc, [name])
    begin, end, marked = _marked(name)
    Path(doc).write_text(marked.sub(lambda _: f"{begin}\n{text}\n{end}", Path(doc).read_text()))
