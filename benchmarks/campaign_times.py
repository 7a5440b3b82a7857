"""Wall time of each campaign command, from the stretches in results/campaign_times.tsv.

`benchmarks/campaign.sh` appends one line per stretch of a command (a resumed command has one
per stretch; a stretch that found its run already complete takes a second or two). This sums
them per command, as a markdown table: stretches, wall seconds, first start, last end, and
the last stretch's status (0: finished; 143/130: stopped, to be resumed). Stretches shorter
than ``--min-seconds`` (the passes over runs already complete) are left out, and with them a
command that has no other.

    python benchmarks/campaign_times.py                 # every command
    python benchmarks/campaign_times.py --match online_ik
"""

from __future__ import annotations

import argparse
import csv
import re
from pathlib import Path


def summarise(path: Path, match: str = "", min_seconds: int = 10) -> list[dict]:
    """One row per command: its stretches of at least `min_seconds`, summed."""
    rows: dict[str, dict] = {}
    with open(path, newline="") as f:
        for line in csv.DictReader(f, delimiter="\t"):
            cmd = line["command"]
            if match not in cmd or int(line["seconds"]) < min_seconds:
                continue
            r = rows.setdefault(cmd, {"command": cmd, "stretches": 0, "seconds": 0, "start": line["start"],
                                      "end": line["end"], "status": line["status"], "commits": []})
            r["stretches"] += 1
            r["seconds"] += int(line["seconds"])
            r["start"], r["end"] = min(r["start"], line["start"]), max(r["end"], line["end"])
            r["status"] = line["status"]  # the latest stretch's (lines are appended in time order)
            if line["commit"] not in r["commits"]:
                r["commits"].append(line["commit"])
    return list(rows.values())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--times", type=Path, default=Path("results/campaign_times.tsv"))
    ap.add_argument("--match", default="", help="only commands containing this text")
    ap.add_argument("--min-seconds", type=int, default=10)
    args = ap.parse_args()
    if not args.times.exists():
        raise SystemExit(f"{args.times}: no such file (benchmarks/campaign.sh writes it)")
    print("| command | stretches | wall s | first start | last end | last status | commits |")
    print("|---|---:|---:|---|---|---:|---|")
    for r in summarise(args.times, args.match, args.min_seconds):
        cmd = re.sub(r" --out \S+", "", r["command"])  # this machine's folders
        print(f"| `{cmd}` | {r['stretches']} | {r['seconds']:,} | {r['start']} | {r['end']} | {r['status']} | "
              f"{', '.join(r['commits'])} |")


if __name__ == "__main__":
    main()
