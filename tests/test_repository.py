"""What the repository may hold: no file a clone should not have to carry."""

import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
MAX_BYTES = 5 * 1024 * 1024  # a larger result goes elsewhere (an archive, a release asset), not into every clone


def test_no_tracked_file_is_over_5_mb():
    files = subprocess.run(["git", "ls-files", "-z"], cwd=REPO, capture_output=True, check=True).stdout.split(b"\0")
    sizes = {f.decode(): (REPO / f.decode()).stat().st_size for f in files if f and (REPO / f.decode()).is_file()}
    assert len(sizes) > 100  # git saw the repository
    big = {f: s for f, s in sizes.items() if s > MAX_BYTES}
    assert not big, f"tracked files over 5 MB: {big}"
