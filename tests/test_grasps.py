"""The shipped grasps: five per object, diverse, all passing the simulated grasp trial."""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest

from dgbench.geometry import quat_to_matrix
from dgbench.scenario import grasps as G
from dgbench.scenario.objects import OBJECTS, object_by_name
from dgbench.sim import grasp_check

# Approach directions of one object's grasps must be at least this far apart: 45 degrees,
# the most a box-shaped object allows (see grasps.MIN_SEPARATION_DEG: the 2F-85 closes only
# across its thin side, so the approaches lie on a half circle above the conveyor, which five
# directions split into 45 degree steps at best), and larger than the 30 degree step of the
# candidate grid, so that no two grasps come from neighbouring grid directions.
MIN_APPROACH_ANGLE_DEG = 45.0


@pytest.fixture(scope="module")
def shipped():
    return G.load_grasps()


def test_five_grasps_for_every_object(shipped):
    assert list(shipped) == [o.name for o in OBJECTS]
    for name, grasps in shipped.items():
        assert len(grasps) == G.GRASPS_PER_OBJECT, name


@pytest.mark.parametrize("spec", OBJECTS, ids=lambda o: o.name)
def test_grasps_are_well_formed(shipped, spec):
    raw = json.loads(G.data_path().read_text())["objects"][spec.name]
    for g, row in zip(shipped[spec.name], raw):
        assert np.linalg.norm(g.orientation) == pytest.approx(1.0, abs=1e-4)  # rounded to 1e-5
        rot = quat_to_matrix(g.orientation)
        assert rot.T @ rot == pytest.approx(np.eye(3), abs=1e-4)
        assert g.approach == pytest.approx(row["approach"], abs=1e-4)
        assert g.approach[2] <= 1e-6  # never from below the conveyor
        assert G.MIN_WIDTH <= g.width <= G.MAX_WIDTH < 0.085
        # the TCP lies within the object's bounding box, grown by a pad's half length
        assert np.all(np.asarray(g.position) >= np.asarray(spec.aabb_min) - 0.02)
        assert np.all(np.asarray(g.position) <= np.asarray(spec.aabb_max) + 0.02)
        assert g.pregrasp_position(0.06) == pytest.approx(np.asarray(g.position) - 0.06 * g.approach)


@pytest.mark.parametrize("spec", OBJECTS, ids=lambda o: o.name)
def test_approach_directions_are_diverse(shipped, spec):
    grasps = shipped[spec.name]
    assert grasps[0].approach == pytest.approx([0, 0, -1], abs=1e-6)  # selection starts top-down
    for a, b in itertools.combinations(grasps, 2):
        angle = math.degrees(math.acos(np.clip(a.approach @ b.approach, -1.0, 1.0)))
        assert angle >= MIN_APPROACH_ANGLE_DEG - 0.06, (spec.name, a.approach, b.approach)  # rounding


@pytest.fixture(scope="module")
def client():
    with grasp_check.direct_client() as c:
        yield c


@pytest.mark.parametrize("spec", OBJECTS, ids=lambda o: o.name)
def test_shipped_grasps_pass_in_simulation(shipped, client, spec):
    """Approach from 6 cm, close, lift 10 cm, hold 1 s: lifted > 3 cm and held."""
    for g in shipped[spec.name]:
        res = grasp_check.check_grasp(client, spec, g)
        assert res.passed, (spec.name, g.approach, res)
        assert res.lift > 0.03 and res.held


def test_a_grasp_beside_the_object_fails(client):
    """The check can fail: the same top-down grasp moved 8 cm off the soup can."""
    spec = object_by_name("tomato_soup_can")
    g = G.load_grasps()[spec.name][0]
    off = G.Grasp((g.position[0] + 0.08, g.position[1], g.position[2]), g.orientation, g.width)
    res = grasp_check.check_grasp(client, spec, off)
    assert not res.passed


def test_file_round_trip(shipped):
    text = G.data_path().read_text()
    assert G.dumps(G.grasps_to_dict(shipped)) == text
    assert G.grasps_from_dict(json.loads(text)).keys() == shipped.keys()


def test_line_clipping():
    box = G._PartGeometry(object_by_name("cracker_box").parts[0])
    lo, hi = box.chords(np.array([[-1.0, 0.0, 0.1], [-1.0, 0.0, 0.5]]), np.array([1.0, 0.0, 0.0]))
    assert (lo[0], hi[0]) == pytest.approx((0.97, 1.03)) and lo[1] > hi[1]
    can = G._PartGeometry(object_by_name("tomato_soup_can").parts[0])
    lo, hi = can.chords(np.array([[0.0, -1.0, 0.05], [0.0, -1.0, 0.2]]), np.array([0.0, 1.0, 0.0]))
    assert (lo[0], hi[0]) == pytest.approx((0.967, 1.033)) and lo[1] > hi[1]


@pytest.mark.slow
def test_regeneration_reproduces_the_file():
    from dgbench.sim.grasp_generation import generate_grasps

    assert G.dumps(generate_grasps()) == G.data_path().read_text()
