"""The docs name tests as the proof of what they say (docs/reliability.md's "Shown by" commands): each
test they name exists, so that none of those commands fails with "not found" after a rename."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
REFERENCE = re.compile(r"(tests/[\w/]+\.py)::(\w+)")


def test_every_test_the_docs_name_exists():
    docs = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    named = {(doc.name, path, name) for doc in docs for path, name in REFERENCE.findall(doc.read_text())}
    assert len(named) > 20  # docs/reliability.md alone names dozens
    missing = [(doc, path, name) for doc, path, name in sorted(named)
               if not (ROOT / path).is_file()
               or not re.search(rf"^(?:async )?def {name}\(", (ROOT / path).read_text(), re.M)]
    assert not missing, missing
