"""The links of the README, docs/ and the research log point at files and headings that exist."""

from __future__ import annotations

import re
from functools import cache
from pathlib import Path

ROOT = Path(__file__).parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), *sorted((ROOT / "research").glob("*.md"))]
LINK = re.compile(r"\]\(([^)\s]+)\)")


def heading_anchor(heading: str) -> str:
    """GitHub's anchor of a Markdown heading: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


@cache
def anchors(path: Path) -> frozenset[str]:
    text = re.sub(r"```.*?```", "", path.read_text(), flags=re.S)
    return frozenset(heading_anchor(h) for h in re.findall(r"^#+ (.+)$", text, flags=re.M))


def test_heading_anchor_follows_github():
    assert heading_anchor("Where R-CRR's arm stops") == "where-r-crrs-arm-stops"
    assert heading_anchor("XLA:CPU's older runtime") == "xlacpus-older-runtime"


def test_every_local_link_resolves():
    broken = []
    for doc in DOCS:
        for target in LINK.findall(doc.read_text()):
            if re.match(r"[a-z]+://", target):
                continue
            file_part, _, anchor = target.partition("#")
            linked = (doc.parent / file_part).resolve() if file_part else doc
            if not linked.exists():
                broken.append(f"{doc.name}: {target} (no such file)")
            elif anchor and anchor not in anchors(linked):
                broken.append(f"{doc.name}: {target} (no such heading)")
    assert not broken, "broken links:\n" + "\n".join(broken)


def test_the_readmes_layout_names_every_module_and_script():
    readme = (ROOT / "README.md").read_text()
    layout = readme.split("## Layout", 1)[1].split("```")[1]
    names = set(re.findall(r"[\w-]+(?:\.\w+)?", layout)) | set(re.findall(r"\w+", layout))
    modules = {p.stem for p in (ROOT / "robotime").rglob("*.py") if p.stem != "__init__"}
    scripts = {p.name for p in (ROOT / "benchmarks").glob("*.py")} | {p.name for p in (ROOT / "docs").glob("*.md")}
    folders = {"robotime/", "benchmarks/", "research/", "docs/", "examples/", "scripts/", "tests/"}
    missing = sorted((modules | scripts) - names) + sorted(f for f in folders if f not in layout)
    assert not missing, f"the README's layout lacks {missing}"
