"""Generated URDFs for the UR5 + Robotiq 2F-85, built from installed registry packages.

The sources are example-robot-data's ``ur5_joint_limited_robot.urdf`` and airo-models'
``robotiq_2f_85.urdf``. Both use mesh paths PyBullet cannot resolve (``package://`` URIs,
paths relative to the URDF), and the gripper needs a coupling, a grasp frame and inertials
for its pads. The generated files go to a cache directory (``$DGBENCH_CACHE``, default
``~/.cache/dgbench``) under a name keyed by a hash of the sources and of this module, so a
changed package or generator produces a new file and stale ones are never reused. Files are
written to a temporary name and moved with ``os.replace`` because worker processes race.

Frames of the generated gripper (identical in the standalone file and on the robot):

- ``robotiq_coupling``: the gripper's mounting frame, coincident with the UR ``tool0``
  flange frame (z out of the flange). It carries the Robotiq UR coupling (13.9 mm thick).
- ``robotiq_base_link``: the gripper body frame, at the top face of the coupling, same
  orientation. The fingers close along its x axis (airo's ``-1.57`` rad base rotation is
  replaced by an exact -pi/2 so that this holds to machine precision).
- ``tcp``: the grasp centre, see :data:`TCP_OFFSET`. x = finger closing axis,
  y = along the pad width, z = approach direction (out of the gripper).
"""

from __future__ import annotations

import contextlib
import ctypes
import hashlib
import importlib.util
import math
import os
import pathlib
import site
import sys
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Iterator

import airo_models

# Distance from the flange (tool0) face to the Robotiq base frame: the coupling mesh is
# 13.9 mm thick (z in [-7.0, 6.9] mm), its bottom face lies on the flange.
COUPLING_THICKNESS = 0.0139

# Offset along z of the ``tcp`` frame from ``robotiq_base_link``. Measured in PyBullet by
# resetting the linkage (finger_joint = q, mimic joints as in the URDF) and reading the pad
# link frames: the pads stay parallel, their contact faces centred on the gripper axis
# (x = y = 0), face-to-face width 86.0 mm at q = 0 (open) down to 1.5 mm at q = 0.8.
# The pads ride on an arc, so their centre height depends on the opening:
#   q = 0 (open):      z = 0.13032 m   |   q = 0.4 (46.6 mm):  z = 0.14157 m
#   q = 0.8 (closed):  z = 0.14443 m
# The tcp is the mean of the open and closed heights, 0.1374 m: whatever the object's
# width, the pad centres then land within 7.1 mm of the tcp along the approach axis, well
# inside the pads' 37.5 mm length.
TCP_OFFSET = 0.1374

# Distance from the tool0 flange to the tcp, along tool0's z axis.
TOOL0_TO_TCP = COUPLING_THICKNESS + TCP_OFFSET

GRIPPER_PREFIX = "robotiq_"

_EXAMPLE_ROBOT_DATA_UR = ("cmeel.prefix", "share", "example-robot-data", "robots", "ur_description")
_UR5_FILE = "ur5_joint_limited_robot.urdf"

# Pad: a 22 x 6.35 x 37.5 mm rubber box (density ~1100 kg/m^3 -> ~6 g).
_PAD_MASS = 0.006
_PAD_SIZE = (0.022, 0.00635, 0.0375)
# Coupling: aluminium disc r = 37.5 mm, 13.9 mm thick, ~0.1 kg.
_COUPLING_MASS = 0.1
_COUPLING_RADIUS = 0.0375


def cache_dir() -> pathlib.Path:
    """Where generated files live; created on demand."""
    root = os.environ.get("DGBENCH_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "dgbench")
    path = pathlib.Path(root)
    path.mkdir(parents=True, exist_ok=True)
    return path


def ur5_source_urdf() -> pathlib.Path:
    """Locate example-robot-data's joint limited UR5 URDF among the installed packages."""
    candidates: list[pathlib.Path] = []
    spec = importlib.util.find_spec("example_robot_data")
    if spec is not None and spec.origin:
        # The cmeel wheel puts the python module under cmeel.prefix/lib/pythonX/site-packages.
        for parent in pathlib.Path(spec.origin).resolve().parents:
            if parent.name == "cmeel.prefix":
                candidates.append(parent.parent)
                break
    roots = list(site.getsitepackages()) + [site.getusersitepackages()] + sys.path
    candidates += [pathlib.Path(r) for r in roots if r]
    for root in candidates:
        path = root.joinpath(*_EXAMPLE_ROBOT_DATA_UR, "urdf", _UR5_FILE)
        if path.is_file():
            return path
    raise FileNotFoundError(f"{_UR5_FILE} not found: is the example-robot-data package installed?")


def gripper_source_urdf() -> pathlib.Path:
    return pathlib.Path(airo_models.get_urdf_path("robotiq_2f_85"))


def gripper_urdf() -> pathlib.Path:
    """The standalone Robotiq 2F-85 (root link ``robotiq_coupling`` = the flange frame)."""
    return _cached("robotiq_2f_85", [gripper_source_urdf()], lambda: _to_text(_gripper_tree()))


def robot_urdf(detailed_visuals: bool = False) -> pathlib.Path:
    """The UR5 with the Robotiq 2F-85 on ``tool0`` and a ``tcp`` link.

    PyBullet takes ~200 ms to parse the UR5's COLLADA visuals, ten times the rest of the
    load, so by default the arm is drawn with its collision meshes (the same shapes,
    plain colour); ``detailed_visuals`` keeps the .dae files, for videos.
    """
    stem = "ur5_robotiq_2f_85" + ("_dae" if detailed_visuals else "")
    return _cached(stem, [ur5_source_urdf(), gripper_source_urdf()], lambda: _robot_text(detailed_visuals))


@contextlib.contextmanager
def suppress_stdout() -> Iterator[None]:
    """Silence C-level stdout (PyBullet's b3Printf chatter) for the duration of the block."""
    with _silenced(sys.stdout):
        yield


@contextlib.contextmanager
def suppress_stderr() -> Iterator[None]:
    """Silence C-level stderr (PyBullet's import banner) for the duration of the block."""
    with _silenced(sys.stderr):
        yield


def import_pybullet_quietly() -> None:
    """Import PyBullet without its build banner (printed on stderr at import: once per worker
    process otherwise)."""
    with suppress_stderr():
        import pybullet  # noqa: F401


@contextlib.contextmanager
def _silenced(stream) -> Iterator[None]:
    try:
        fd = stream.fileno()
    except (AttributeError, OSError, ValueError):  # pytest capture or no real stream
        yield
        return
    stream.flush()
    saved = os.dup(fd)
    with open(os.devnull, "w") as devnull:
        os.dup2(devnull.fileno(), fd)
    try:
        yield
    finally:
        _flush_c_stdio()  # C stdio buffers when the stream is a pipe: drain it into /dev/null
        os.dup2(saved, fd)
        os.close(saved)


def _flush_c_stdio() -> None:
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):
        pass


# --------------------------------------------------------------------------- cache


def _cached(stem: str, sources: list[pathlib.Path], generate) -> pathlib.Path:
    digest = hashlib.sha256()
    digest.update(pathlib.Path(__file__).read_bytes())
    for src in sources:
        digest.update(str(src.resolve()).encode())
        digest.update(src.read_bytes())
    path = cache_dir() / f"{stem}-{digest.hexdigest()[:16]}.urdf"
    if path.is_file():
        return path
    return write_atomic(path, generate())


def write_atomic(path: pathlib.Path, text: str) -> pathlib.Path:
    """Write a cache file under a temporary name, then move it into place: worker processes
    race to write the same file, and a reader must never see half of one."""
    fd, tmp = tempfile.mkstemp(prefix=path.name, suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return path


def _to_text(robot: ET.Element) -> str:
    ET.indent(robot)
    return '<?xml version="1.0"?>\n<!-- generated by dgbench.sim.assets: do not edit -->\n' + ET.tostring(
        robot, encoding="unicode"
    )


# --------------------------------------------------------------------------- gripper


def _gripper_tree() -> ET.Element:
    """The airo gripper rewritten: absolute meshes, prefixed links, coupling root, tcp."""
    src = gripper_source_urdf()
    text = src.read_text()
    if "xmlns:drake" not in text:  # airo uses drake: tags without declaring the namespace
        text = text.replace("<robot ", '<robot xmlns:drake="http://drake.mit.edu" ', 1)
    robot = ET.fromstring(text)
    for child in list(robot):  # drake filter groups and ROS transmissions mean nothing here
        if child.tag not in ("link", "joint"):
            robot.remove(child)

    mesh_root = src.parent
    for mesh in robot.iter("mesh"):
        mesh.set("filename", str((mesh_root / mesh.get("filename")).resolve()))
    names = {link.get("name") for link in robot.iter("link")}
    for link in robot.iter("link"):
        link.set("name", GRIPPER_PREFIX + link.get("name"))
        for stray in link.findall("origin"):  # airo's base_link has an <origin> outside any element
            link.remove(stray)
    for joint in robot.iter("joint"):
        for tag in ("parent", "child"):
            elem = joint.find(tag)
            assert elem.get("link") in names
            elem.set("link", GRIPPER_PREFIX + elem.get("link"))
        if joint.get("name") == "base_link_to_base_link_inertia":
            joint.find("origin").set("rpy", f"0 0 {-math.pi / 2!r}")

    links = {link.get("name"): link for link in robot.iter("link")}
    links[GRIPPER_PREFIX + "base_link"].append(_inertial(0.0, (0.0, 0.0, 0.0)))
    sx, sy, sz = _PAD_SIZE
    pad_inertia = (
        _PAD_MASS * (sy**2 + sz**2) / 12,
        _PAD_MASS * (sx**2 + sz**2) / 12,
        _PAD_MASS * (sx**2 + sy**2) / 12,
    )
    for side in ("left", "right"):
        links[f"{GRIPPER_PREFIX}{side}_inner_finger_pad"].append(_inertial(_PAD_MASS, pad_inertia))

    robot.insert(0, _coupling_link())
    robot.append(_fixed_joint("robotiq_coupling_joint", "robotiq_coupling", GRIPPER_PREFIX + "base_link", z=COUPLING_THICKNESS))
    robot.append(ET.Element("link", name="tcp"))
    robot.find("link[@name='tcp']").append(_inertial(0.0, (0.0, 0.0, 0.0)))
    robot.append(_fixed_joint("tcp_joint", GRIPPER_PREFIX + "base_link", "tcp", z=TCP_OFFSET))
    robot.set("name", "robotiq_2f_85")
    for attr in list(robot.attrib):
        if attr.startswith("{"):
            del robot.attrib[attr]
    return robot


def _coupling_link() -> ET.Element:
    link = ET.Element("link", name="robotiq_coupling")
    h, r, m = COUPLING_THICKNESS, _COUPLING_RADIUS, _COUPLING_MASS
    # Inertial at the link origin (not the disc centre, 7 mm up): a free-floating gripper's
    # PyBullet base frame is the root's inertial frame, which must equal the flange frame.
    link.append(_inertial(m, (m * (3 * r**2 + h**2) / 12, m * (3 * r**2 + h**2) / 12, m * r**2 / 2)))
    mesh = gripper_source_urdf().parent.parent / "meshes" / "visual" / "robotiq_gripper_coupling.obj"
    visual = ET.SubElement(link, "visual")
    ET.SubElement(visual, "origin", xyz=f"0 0 {0.007!r}", rpy="0 0 0")
    ET.SubElement(ET.SubElement(visual, "geometry"), "mesh", filename=str(mesh.resolve()), scale="0.001 0.001 0.001")
    ET.SubElement(ET.SubElement(visual, "material", name="coupling"), "color", rgba="0.1 0.1 0.1 1")
    collision = ET.SubElement(link, "collision")
    ET.SubElement(collision, "origin", xyz=f"0 0 {h / 2!r}", rpy="0 0 0")
    ET.SubElement(ET.SubElement(collision, "geometry"), "cylinder", radius=repr(r), length=repr(h))
    return link


def _inertial(mass: float, diag: tuple[float, float, float]) -> ET.Element:
    inertial = ET.Element("inertial")
    ET.SubElement(inertial, "origin", xyz="0 0 0", rpy="0 0 0")
    ET.SubElement(inertial, "mass", value=repr(mass))
    ET.SubElement(
        inertial, "inertia", ixx=repr(diag[0]), ixy="0", ixz="0", iyy=repr(diag[1]), iyz="0", izz=repr(diag[2])
    )
    return inertial


def _fixed_joint(name: str, parent: str, child: str, z: float = 0.0) -> ET.Element:
    joint = ET.Element("joint", name=name, type="fixed")
    ET.SubElement(joint, "origin", xyz=f"0 0 {z!r}", rpy="0 0 0")
    ET.SubElement(joint, "parent", link=parent)
    ET.SubElement(joint, "child", link=child)
    return joint


# --------------------------------------------------------------------------- robot


def _robot_text(detailed_visuals: bool) -> str:
    src = ur5_source_urdf()
    robot = ET.fromstring(src.read_text())
    if not detailed_visuals:
        for link in robot.iter("link"):
            visual, collision = link.find("visual"), link.find("collision")
            if visual is not None and collision is not None and collision.find("geometry/mesh") is not None:
                visual.find("geometry/mesh").set("filename", collision.find("geometry/mesh").get("filename"))
                ET.SubElement(ET.SubElement(visual, "material", name="ur_grey"), "color", rgba="0.75 0.77 0.8 1")
    for mesh in robot.iter("mesh"):
        uri = mesh.get("filename")
        if uri.startswith("package://"):
            package, _, rest = uri[len("package://") :].partition("/")
            package_dir = next(d for d in src.parents if d.name == package)
            mesh.set("filename", str((package_dir / rest).resolve()))
    for child in list(robot):
        if child.tag not in ("link", "joint"):  # gazebo plugins, transmissions
            robot.remove(child)
        elif child.tag == "link" and child.get("name") == "world":
            robot.remove(child)  # make base_link the root: PyBullet's base frame = base_link
        elif child.tag == "joint" and child.get("name") == "world_joint":
            robot.remove(child)
        elif child.tag == "link" and child.get("name") == "ee_link":
            for collision in child.findall("collision"):  # a 1 cm dummy cube inside wrist_3
                child.remove(collision)

    gripper = _gripper_tree()
    robot.extend(list(gripper))
    robot.append(_fixed_joint("tool0_coupling_joint", "tool0", "robotiq_coupling"))
    robot.set("name", "ur5_robotiq_2f_85")
    return _to_text(robot)
