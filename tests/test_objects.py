"""The YCB object specs and the PyBullet bodies built from them (objects, obstacles, conveyor)."""

from __future__ import annotations

import math
import time

import numpy as np
import pybullet as p
import pytest

from dgbench.geometry import yaw_quat
from dgbench.scenario.grasps import MAX_WIDTH
from dgbench.scenario.objects import OBJECTS, Part, convex_hull, object_by_name
from dgbench.scenario.obstacle import Obstacle
from dgbench.sim.bodies import (
    CONVEYOR_SIZE,
    create_conveyor,
    create_object,
    create_obstacle,
    frame_pose,
    reset_frame_pose,
)

# Calli et al. 2015, Table 1: dimensions (mm) and mass (g), typed in again independently of
# dgbench.scenario.objects. Boxes: depth x width x height; cans and mug: diameter x height;
# bleach: the table's 250 x 98 x 65 is height x width x depth.
PUBLISHED = {
    "cracker_box": ("003_cracker_box", (60, 158, 210), 411),
    "sugar_box": ("004_sugar_box", (38, 89, 175), 514),
    "tomato_soup_can": ("005_tomato_soup_can", (66, 66, 101), 349),
    "potted_meat_can": ("010_potted_meat_can", (50, 97, 82), 370),
    "mustard_bottle": ("006_mustard_bottle", (50, 85, 175), 603),
    "bleach_cleanser": ("021_bleach_cleanser", (65, 98, 250), 1131),
    "mug": ("025_mug", (80, 80, 82), 118),
}


@pytest.fixture
def client():
    c = p.connect(p.DIRECT)
    p.setGravity(0, 0, -9.81, physicsClientId=c)
    yield c
    p.disconnect(c)


def test_seven_objects_in_a_fixed_order():
    assert [o.name for o in OBJECTS] == list(PUBLISHED)
    assert object_by_name("mug") is OBJECTS[-1]
    with pytest.raises(ValueError, match="unknown object"):
        object_by_name("banana")


@pytest.mark.parametrize("spec", OBJECTS, ids=lambda o: o.name)
def test_published_dimensions_and_mass(spec):
    ycb_id, mm, grams = PUBLISHED[spec.name]
    assert spec.ycb_id == ycb_id
    assert spec.mass == pytest.approx(grams / 1000)
    assert spec.dimensions == pytest.approx(tuple(v / 1000 for v in mm))
    extents = np.array(spec.extents)
    if spec.name == "mug":  # the body is 80 x 82 mm; the handle adds to +x only
        assert extents[1:] == pytest.approx(spec.dimensions[1:], abs=1e-9)
        assert spec.aabb_min[0] == pytest.approx(-0.040) and 0.1 < extents[0] < 0.11
    else:
        assert extents == pytest.approx(spec.dimensions, abs=1e-9)
    # Frame: origin at the centre of the bottom face.
    assert spec.aabb_min[2] == pytest.approx(0.0, abs=1e-12)
    if spec.name != "mug":
        assert np.array(spec.aabb_min[:2]) == pytest.approx(-np.array(spec.aabb_max[:2]))


@pytest.mark.parametrize("spec", OBJECTS, ids=lambda o: o.name)
def test_fits_the_gripper(spec):
    """Some part is narrower than the 2F-85's usable opening across a horizontal axis."""
    narrowest = min(min(part.aabb()[1][:2] - part.aabb()[0][:2]) for part in spec.parts)
    assert narrowest <= MAX_WIDTH < 0.085


def test_concave_objects_have_several_parts():
    for name in ("mustard_bottle", "bleach_cleanser", "mug"):
        assert len(object_by_name(name).parts) >= 3
    mug = object_by_name("mug")
    assert not mug.contains(np.array([[0.0, 0.0, 0.05]]))[0]  # hollow
    assert mug.contains(np.array([[0.0375, 0.0, 0.05], [0.061, 0.0, 0.045]])).all()  # wall, handle


@pytest.mark.parametrize("spec", OBJECTS, ids=lambda o: o.name)
def test_mass_properties(spec):
    com, inertia = spec.mass_properties()
    assert np.all(com > np.array(spec.aabb_min)) and np.all(com < np.array(spec.aabb_max))
    eig = np.linalg.eigvalsh(inertia)
    assert np.all(eig > 0)
    assert np.allclose(inertia, inertia.T)


def test_convex_hull_of_a_cube():
    v = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    normals, offsets, tris = convex_hull(v)
    assert len(normals) == 6 and len(tris) == 12
    part = Part("mesh", (1, 1, 1), vertices=tuple(map(tuple, v)))
    vol, centre, inertia = part.mass_properties()
    assert vol == pytest.approx(1.0)
    assert centre == pytest.approx([0.5, 0.5, 0.5])
    assert np.diag(inertia) == pytest.approx([1 / 6] * 3)  # unit density: (1 + 1) / 12


def test_mesh_volume_matches_its_shape():
    meat = object_by_name("potted_meat_can").parts[0]
    r = 0.010  # rounded-rectangle prism: box minus the corners' (4 - pi) r^2
    expected = 0.050 * 0.097 * 0.082 - (4 - math.pi) * r * r * 0.082
    assert meat.mass_properties()[0] == pytest.approx(expected, rel=0.01)


# --------------------------------------------------------------------------- bodies


@pytest.mark.parametrize("spec", OBJECTS, ids=lambda o: o.name)
def test_create_object_rests_on_the_platform(client, spec):
    platform = create_conveyor(client, (0.3, -0.2, 0.01), 0.4)
    p.changeDynamics(platform, -1, mass=0.0, physicsClientId=client)
    body = create_object(client, spec, (0.3, -0.2, 0.01), yaw_quat(0.4))
    assert p.getDynamicsInfo(body, -1, physicsClientId=client)[0] == pytest.approx(spec.mass)
    assert p.getDynamicsInfo(body, -1, physicsClientId=client)[1] == pytest.approx(spec.friction)
    for _ in range(240):
        p.stepSimulation(physicsClientId=client)
    pos, quat = frame_pose(client, body)
    assert pos == pytest.approx((0.3, -0.2, 0.01), abs=1e-3)  # no sinking, no drift
    assert abs(quat[2]) == pytest.approx(abs(yaw_quat(0.4)[2]), abs=1e-3)
    lo, hi = p.getAABB(body, physicsClientId=client)
    assert hi[2] - lo[2] == pytest.approx(spec.height, abs=5e-3)  # PyBullet pads mesh AABBs
    # The body reports its centre of mass; frame_pose undoes that.
    com, _ = spec.mass_properties()
    base = p.getBasePositionAndOrientation(body, physicsClientId=client)[0]
    assert base[2] == pytest.approx(0.01 + com[2], abs=1e-3)


def test_frame_pose_round_trip(client):
    body = create_object(client, object_by_name("mug"), (0, 0, 0))
    reset_frame_pose(client, body, (0.1, 0.2, 0.3), yaw_quat(1.0))
    pos, quat = frame_pose(client, body)
    assert pos == pytest.approx((0.1, 0.2, 0.3), abs=1e-6)  # PyBullet keeps some frames in float32
    assert quat == pytest.approx(yaw_quat(1.0), abs=1e-6)


def test_body_creation_is_fast(client):
    create_object(client, object_by_name("mug"), (5, 5, 5))  # writes the mesh cache once
    start = time.perf_counter()
    for i, spec in enumerate(OBJECTS * 5):
        create_object(client, spec, (i, 0, 0))
    per_object = (time.perf_counter() - start) / (5 * len(OBJECTS))
    start = time.perf_counter()
    for i in range(20):
        create_obstacle(client, Obstacle("trapezoid", (i, 1, 0), (0, 0, 0, 1), (0.2, 0.1, 0.02), 0.1))
        create_obstacle(client, Obstacle("cylinder", (i, 2, 0), (0, 0, 0, 1), (0.1, 0.1, 0.3)))
    per_obstacle = (time.perf_counter() - start) / 40
    assert per_object < 0.02 and per_obstacle < 0.01


ROT = yaw_quat(math.pi / 2)  # a quarter turn swaps the x and y extents


@pytest.mark.parametrize(
    "obstacle, half",
    [
        (Obstacle("box", (1, 2, 0.5), (0, 0, 0, 1), (0.1, 0.2, 0.3)), (0.05, 0.1, 0.15)),
        (Obstacle("box", (1, 2, 0.5), ROT, (0.1, 0.2, 0.3)), (0.1, 0.05, 0.15)),
        (Obstacle("cylinder", (0, 0, 0.2), (0, 0, 0, 1), (0.08, 0.08, 0.4)), (0.04, 0.04, 0.2)),
        (Obstacle("trapezoid", (0.5, 0, 0.6), (0, 0, 0, 1), (0.2, 0.1, 0.02), 0.12), (0.1, 0.05, 0.01)),
        (Obstacle("trapezoid", (0.5, 0, 0.6), ROT, (0.2, 0.1, 0.02), 0.12), (0.05, 0.1, 0.01)),
    ],
    ids=["box", "box-rotated", "cylinder", "trapezoid", "trapezoid-rotated"],
)
def test_create_obstacle_aabb(client, obstacle, half):
    body = create_obstacle(client, obstacle)
    p.stepSimulation(physicsClientId=client)  # refresh the broadphase AABB
    assert p.getDynamicsInfo(body, -1, physicsClientId=client)[0] == 0.0  # static
    lo, hi = p.getAABB(body, physicsClientId=client)
    assert lo == pytest.approx(np.subtract(obstacle.position, half), abs=2e-3)
    assert hi == pytest.approx(np.add(obstacle.position, half), abs=2e-3)
    assert p.getBasePositionAndOrientation(body, physicsClientId=client)[0] == pytest.approx(obstacle.position)


def test_trapezoid_is_narrow_at_minus_y(client):
    body = create_obstacle(client, Obstacle("trapezoid", (0, 0, 0), (0, 0, 0, 1), (0.2, 0.1, 0.02), 0.05))
    probe = p.createMultiBody(0, p.createCollisionShape(p.GEOM_SPHERE, radius=0.001, physicsClientId=client), physicsClientId=client)
    for (x, y), inside in [((0.09, 0.045), True), ((0.09, -0.045), False), ((0.02, -0.045), True)]:
        p.resetBasePositionAndOrientation(probe, (x, y, 0), (0, 0, 0, 1), physicsClientId=client)
        assert bool(p.getClosestPoints(body, probe, 0.0, physicsClientId=client)) == inside


def test_conveyor_platform(client):
    body = create_conveyor(client, (0.4, 0.1, 0.01), 0.3)
    pos, quat = p.getBasePositionAndOrientation(body, physicsClientId=client)
    assert pos == pytest.approx((0.4, 0.1, 0.01))  # frame (and inertial frame) = top centre
    assert quat == pytest.approx(yaw_quat(0.3))
    info = p.getDynamicsInfo(body, -1, physicsClientId=client)
    assert info[0] > 0 and info[1] >= 1.0  # driven by a constraint, grips the object
    reset = p.getAABB(body, physicsClientId=client)
    assert reset[1][2] == pytest.approx(0.01, abs=1e-6) and reset[0][2] == pytest.approx(0.01 - CONVEYOR_SIZE[2], abs=1e-6)
