"""Regenerating the shipped grasps: the procedure of :mod:`dgbench.scenario.grasps`, each pick
checked in simulation (:mod:`.grasp_check`).

``python -m dgbench.sim.grasp_generation --write`` rewrites ``dgbench/data/grasps.json``
(byte-identical on the same platform; ``tests/test_grasps.py`` checks it).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

import numpy as np

from ..scenario.grasps import Grasp, candidates, data_path, dumps, grasps_to_dict, select
from ..scenario.objects import OBJECTS
from . import grasp_check


def generate_grasps(log: Callable[[str], None] | None = None) -> dict:
    """Run the whole procedure for every object; returns the file's JSON document."""
    with grasp_check.direct_client() as client:
        model = grasp_check.measure_gripper(client)
        grasps = {}
        for spec in OBJECTS:
            cands = candidates(spec, model)

            def check(g: Grasp, spec=spec) -> bool:
                res = grasp_check.check_grasp(client, spec, g)
                if log:
                    log(f"  {spec.name}: approach {np.round(g.approach, 2)} width {g.width * 1000:.1f} mm -> "
                        f"{'pass' if res.passed else res.reason}")
                return res.passed

            chosen = select(cands, check)
            if log:
                log(f"{spec.name}: {len(cands)} candidates, chose {len(chosen)}")
            grasps[spec.name] = tuple(chosen)
    return grasps_to_dict(grasps)


# --------------------------------------------------------------------------- command line


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m dgbench.sim.grasp_generation", description=__doc__.split("\n")[0])
    parser.add_argument("--write", action="store_true", help="regenerate dgbench/data/grasps.json")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    doc = generate_grasps(log=None if args.quiet else print)
    text = dumps(doc)
    if args.write:
        data_path().parent.mkdir(parents=True, exist_ok=True)
        data_path().write_text(text)
        print(f"wrote {data_path()}")
    else:
        print(text, end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
