"""What the repository may hold: no file a clone should not have to carry."""

import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
MAX_BYTES = 5 * 1024 * 1024  # a larger result goes elsewhere (an archive, a release asset), not into every clone


def tracked(*paths: str) -> list[str]:
    """The repository's files that git tracks, under ``paths`` (a stray untracked file must decide no test)."""
    out = subprocess.run(["git", "ls-files", "-z", "--", *paths], cwd=REPO, capture_output=True, check=True).stdout
    return list(filter(None, out.decode().split("\0")))


def test_no_tracked_file_is_over_5_mb():
    sizes = {f: (REPO / f).stat().st_size for f in tracked() if (REPO / f).is_file()}
    assert len(sizes) > 100  # git saw the repository
    big = {f: s for f, s in sizes.items() if s > MAX_BYTES}
    assert not big, f"tracked files over 5 MB: {big}"


def _tracked_text(*paths: str) -> dict[str, str]:
    texts = {}
    for name in tracked(*paths):
        data = (REPO / name).read_bytes() if (REPO / name).is_file() else b""
        if b"\0" not in data[:8192]:  # text files only (parquet and images hold no paths a reader sees)
            texts[name] = data.decode("utf-8", errors="replace")
    return texts


def test_no_absolute_path_of_a_machine():
    import re

    machine = re.compile(r"(?<![\w.])/(work|root|home|Users)/\w")
    hits = [f"{name}:{i}" for name, text in _tracked_text().items() for i, line in enumerate(text.splitlines(), 1)
            if machine.search(line)]
    assert not hits, f"machine paths: {hits[:20]}"


def test_the_lab_and_the_tests_do_not_reach_into_each_other():
    """Tests never execute benchmark scripts; benchmarks import no test code; no script stages or commits."""
    import re

    tests = _tracked_text("tests")
    assert len(tests) > 20
    runs_benchmark = re.compile(r"benchmarks[/\"', ]+\w+\.(py|sh)")
    assert not [n for n, t in tests.items() if n != "tests/test_repository.py" and runs_benchmark.search(t)]
    benches = _tracked_text("benchmarks", ".ci")
    imports_tests = re.compile(r"^\s*(from|import)\s+(tests|conftest)\b|sys\.path.*tests", re.M)
    assert not [n for n, t in benches.items() if imports_tests.search(t)]
    commits = re.compile(r"\bgit\s+(-C\s+\S+\s+)?(add|commit|stage)\b")
    scripts = {n: t for n, t in {**benches, **_tracked_text("dgbench")}.items() if n.endswith((".sh", ".py", "run"))}
    offenders = [n for n, t in scripts.items() for line in t.splitlines()
                 if commits.search(line) and not line.lstrip().startswith(("#", "echo", "printf", '"', "'"))]
    assert not offenders, f"scripts that stage or commit by themselves: {offenders}"
