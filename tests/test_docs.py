"""The docs: the site builds with `mkdocs build --strict` (a broken link or reference fails), the
README stays short, and no Markdown link leaves the repository (a clone must hold every target)."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README_MAX_BYTES = 15_000

# [text](target) and ![alt](target); the target ends at whitespace or ")" (a title may follow).
LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
FENCE = re.compile(r"^(```|~~~).*?^\1", re.S | re.M)
INLINE_CODE = re.compile(r"`[^`\n]*`")


def markdown_files() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]


def links(text: str) -> list[str]:
    """Link targets outside code (a command in backticks may name any path)."""
    text = INLINE_CODE.sub("", FENCE.sub("", text))
    return LINK.findall(text)


def escapes(md: Path, target: str) -> str | None:
    """Why `target`, linked from `md`, leaves the repository, or None if it stays inside."""
    if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I):
        return "an external URL (the docs must work offline)"
    if "shared/" in target and ".." in target:
        return "the lab's shared folder, which a clone does not have"
    path = target.split("#", 1)[0]
    if not path:
        return None
    if path.startswith("/"):
        return "an absolute path"
    resolved = (md.parent / path).resolve()
    if not resolved.is_relative_to(ROOT):
        return "a path outside the repository"
    return None


def test_link_check_catches_escapes():
    md = ROOT / "docs" / "x.md"
    assert escapes(md, "../../shared/DESIGN.md")
    assert escapes(md, "../../../etc/passwd")
    assert escapes(md, "https://example.org")
    assert escapes(md, "/etc/passwd")
    assert escapes(md, "episode.md#clock") is None
    assert escapes(ROOT / "README.md", "docs/install.md") is None
    assert links("see [a](x.md) and `[b](../../y.md)`\n```\n[c](../../z.md)\n```\n") == ["x.md"]


def test_readme_is_short():
    size = (ROOT / "README.md").stat().st_size
    assert size <= README_MAX_BYTES, f"README.md is {size:,} bytes, over {README_MAX_BYTES:,}: move detail into docs/"


@pytest.mark.parametrize("md", markdown_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_no_link_leaves_the_repository(md):
    bad = [(t, why) for t in links(md.read_text(encoding="utf-8")) if (why := escapes(md, t))]
    assert not bad, f"{md.relative_to(ROOT)} links out of the repository: {bad}"


def test_readme_links_resolve():
    """mkdocs checks the site's links; the README is outside the site, so check its own here."""
    missing = [t for t in links((ROOT / "README.md").read_text(encoding="utf-8")) if not (ROOT / t.split("#", 1)[0]).exists()]
    assert not missing, f"README.md links to missing files: {missing}"


def test_mkdocs_build_strict(tmp_path):
    # griffe reads dgbench from this checkout (the handler's paths: ["."]); PYTHONPATH keeps it first if griffe imports
    path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)
    env = {**os.environ, "PYTHONPATH": path, "NO_MKDOCS_2_WARNING": "1"}
    proc = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, f"mkdocs build --strict failed:\n{proc.stdout}\n{proc.stderr}"
    assert (tmp_path / "site" / "api.html").read_text(encoding="utf-8").count("dgbench.api.params.MetaParams") > 0
