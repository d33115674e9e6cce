"""The repository stands alone: no tracked text file refers to a place a clone does not have.

Every tracked text file (git ls-files) is scanned for: the design notes and paper that lived beside the repository
(`../shared/...`), relative paths that climb out of the repository, absolute paths of a development machine,
Markdown links to files that do not exist, and web links other than citations and the XML schemas the ROS and Fast
DDS formats name. The design and the paper's summary are docs/DESIGN.md and docs/PAPER.md.
"""

import collections
import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SELF = Path(__file__).resolve().relative_to(ROOT).as_posix()  # holds the patterns and examples of them

# Web addresses a file may carry: citations (DOIs) and the schema namespaces the file formats require.
ALLOWED_URL_PREFIXES = (
    "https://doi.org/",
    "http://download.ros.org/schema/",  # package.xml format 3
    "http://www.w3.org/2001/XMLSchema",
    "http://www.eprosima.com/XMLSchemas/",  # Fast DDS profile namespace
)
SHARED = re.compile(r"\.\./shared\b|\bshared/(?:DESIGN\.md|paper/)")
UP_PATH = re.compile(r"(?<![\w.])((?:\.\./)+[\w.\-/]*)")
MACHINE_PATH = re.compile(r"(?<![\w.])/(?:work|home|root|Users)/[\w.\-]+")
URL = re.compile(r"https?://[^\s)>\"'`\]]+")
MD_LINK = re.compile(r"\]\(([^)\s]+)\)")


def problems(rel_path: str, text: str, root: Path = ROOT) -> list[str]:
    """What in `text` (the file `rel_path` of the repository at `root`) points outside the repository."""
    found = []
    base = (root / rel_path).parent
    for n, line in enumerate(text.splitlines(), 1):
        where = f"{rel_path}:{n}"
        if SHARED.search(line):
            found.append(f"{where}: refers to ../shared (use docs/DESIGN.md, docs/PAPER.md): {line.strip()}")
        for m in UP_PATH.finditer(line):
            target = (base / m.group(1)).resolve()
            if not target.is_relative_to(root.resolve()):
                found.append(f"{where}: {m.group(1)} leaves the repository")
        for m in MACHINE_PATH.finditer(line):
            found.append(f"{where}: absolute path of a machine: {m.group(0)}")
        for m in URL.finditer(line):
            if not m.group(0).startswith(ALLOWED_URL_PREFIXES):
                found.append(f"{where}: web link that is no citation: {m.group(0)}")
        if rel_path.endswith(".md"):
            for m in MD_LINK.finditer(line):
                target = m.group(1).split("#", 1)[0]
                if not target or re.match(r"[a-z]+:", target):
                    continue  # an anchor in the page, or a URL (checked above)
                if not (base / target).exists():
                    found.append(f"{where}: link to a missing file: {m.group(1)}")
    return found


def tracked_text_files() -> list[str]:
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout: the tracked files are unknown")
    out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    files = []
    for rel in out.decode().split("\0"):
        path = ROOT / rel
        if not rel or not path.is_file():
            continue
        data = path.read_bytes()
        if b"\0" in data[:8192]:
            continue  # binary (images)
        files.append(rel)
    return files


def test_no_tracked_file_points_outside_the_repository():
    files = tracked_text_files()
    assert any(f == "docs/DESIGN.md" for f in files) and any(f == "docs/PAPER.md" for f in files)
    found = []
    for rel in files:
        if rel == SELF:
            continue
        text = (ROOT / rel).read_text(encoding="utf-8", errors="replace")
        found += problems(rel, text)
    assert not found, "\n".join(found)


def test_the_scan_finds_each_kind_of_outside_reference(tmp_path):
    (tmp_path / "docs").mkdir()
    (tmp_path / "src").mkdir()
    (tmp_path / "docs" / "DESIGN.md").write_text("x")
    text = "\n".join(
        [
            "Design: `../shared/DESIGN.md`.",  # 1: the old place of the design
            "the paper in shared/paper/zhao.txt",  # 2
            "built from ../src",  # 3: inside (docs/../src): fine
            "see ../../elsewhere/notes.md",  # 4: climbs out
            "a log in /work/main/out",  # 5
            "[design](DESIGN.md), [gone](MISSING.md), [anchor](#frames)",  # 6: one missing file
            "cited: https://doi.org/10.1371/journal.pone.0226912",  # 7: fine
            "see https://example.com/blog",  # 8
        ]
    )
    found = problems("docs/page.md", text, root=tmp_path)
    lines = sorted(int(p.split(":")[1]) for p in found)
    assert lines == [1, 2, 4, 5, 6, 8], found
    assert any("MISSING.md" in p for p in found) and not any("#frames" in p for p in found)


def test_no_two_test_files_share_a_name():
    # pytest imports test files by their basename (rootdir import mode): a second test_x.py anywhere under tests/
    # stops the whole run at collection ("import file mismatch")
    names = collections.Counter(p.name for p in (ROOT / "tests").rglob("test_*.py"))
    assert not [n for n, k in names.items() if k > 1]
