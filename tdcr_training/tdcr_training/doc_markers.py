"""The generated parts of the docs: what stands between <!-- NAME:begin --> and <!-- NAME:end -->.

Every figure of a doc is written by the command that measures it; such a command writes its
tables between its markers and leaves the prose around them as it is.
"""

import re
from pathlib import Path


def write_marked(doc: str | Path, name: str, text: str) -> None:
    """Replace what stands between the markers `name` in `doc` with `text`; ValueError (naming
    the file and the markers) where `doc` has no such markers."""
    doc = Path(doc)
    begin, end = f"<!-- {name}:begin -->", f"<!-- {name}:end -->"
    content = doc.read_text()
    marked = re.compile(re.escape(begin) + r"\n.*?" + re.escape(end), re.S)
    if not marked.search(content):
        raise ValueError(f"{doc}: no {begin} ... {end} markers")
    doc.write_text(marked.sub(lambda _: f"{begin}\n{text}\n{end}", content))
