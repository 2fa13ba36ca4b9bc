"""The arm's planar geometry as the reach task, the subject and the assist need it.

Read once from the URDFs in use (``urdf/xrm.urdf``, ``urdf/workspace.urdf``), never restated:
the link lengths, the fingertip pad, the servo bodies that can touch a wall, the box's yaw
and its side walls. All joints turn about vertical axes, so the arm is a planar chain.

Coordinates are the **box frame**, m: origin on the shoulder axis, ``u`` along the box
centre line towards the rear wall, ``v`` across it, + = the operator's left (CCW, stick
+x). Joint angles are rad: the shoulder from the box centre line, the others relative to
their parent link (0 = straight), + = CCW, as ``sim.servo.position_to_rad`` gives them for
the distal joints.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from xrm_teleop.assets import URDF_DIR
from xrm_teleop.errors import DataError
from xrm_teleop.sim.arm import SHOULDER_CENTRE_RAW
from xrm_teleop.sim.servo import RAD_PER_UNIT

N_JOINTS = 4
# AX-12 joint mode reaches +-150 deg about the servo centre.
JOINT_LIMIT_RAD = math.radians(150.0)


@dataclass(frozen=True)
class ArmGeometry:
    """The planar arm and its box, from the URDFs (m, rad)."""

    links: tuple[
        float, float, float, float
    ]  # shoulder->elbow, elbow->wrist, wrist->hand, hand->pad
    pad_radius: float
    # (link index, distance from that link's joint, radius): the parts that can touch a wall
    bodies: tuple[tuple[int, float, float], ...]
    box_yaw: float  # rad of the box centre line from the URDF x axis
    wall_v: float  # inner faces of the side walls at v = +-wall_v
    rear_u: float  # inner face of the rear wall
    front_u: float  # the box's open front edge
    height: float  # the arm's plane above the mount base (URDF z)

    @property
    def reach(self) -> float:
        """Shoulder axis to pad centre, arm straight."""
        return float(sum(self.links))

    def to_world(self, u: float, v: float) -> tuple[float, float, float]:
        """A box-frame point as URDF world coordinates (m), in the arm's plane."""
        c, s = math.cos(self.box_yaw), math.sin(self.box_yaw)
        return (c * u - s * v, s * u + c * v, self.height)


def _xyz(elem: ET.Element | None) -> tuple[float, float, float]:
    if elem is None:
        return (0.0, 0.0, 0.0)
    x, y, z = (float(t) for t in elem.get("xyz", "0 0 0").split())
    return (x, y, z)


def _child(elem: ET.Element, path: str) -> ET.Element:
    """``elem``'s sub-element at ``path``; AttributeError (a malformed URDF) when missing."""
    found = elem.find(path)
    if found is None:
        raise AttributeError(path)
    return found


def _attr(elem: ET.Element, name: str) -> str:
    """``elem``'s attribute ``name``; AttributeError (a malformed URDF) when missing."""
    value = elem.get(name)
    if value is None:
        raise AttributeError(name)
    return value


@lru_cache(maxsize=4)
def arm_geometry(urdf_dir: Path = URDF_DIR) -> ArmGeometry:
    """The geometry of the URDFs in ``urdf_dir`` (DataError naming the file if unreadable)."""
    arm_file, box_file = Path(urdf_dir) / "xrm.urdf", Path(urdf_dir) / "workspace.urdf"
    try:
        arm, box = ET.parse(arm_file).getroot(), ET.parse(box_file).getroot()
    except (OSError, ET.ParseError) as exc:
        raise DataError(f"{urdf_dir}: cannot read the arm's URDFs ({exc})") from None
    joints = {j.get("name"): j for j in arm.iter("joint")}
    try:
        names = ("shoulder", "elbow", "wrist", "hand")
        child = [_attr(_child(joints[n], "child"), "link") for n in names]
        lengths = [_xyz(joints[n].find("origin"))[0] for n in ("elbow", "wrist", "hand")]
        height = _xyz(joints["shoulder"].find("origin"))[2]
    except (KeyError, AttributeError):
        raise DataError(f"{arm_file}: expected joints shoulder, elbow, wrist, hand") from None
    links = {link.get("name"): link for link in arm.iter("link")}
    bodies = []
    pad = (0.0, 0.0)
    try:
        for index, name in enumerate(child):
            for col in links[name].iter("collision"):
                x = _xyz(col.find("origin"))[0]
                geom = _child(col, "geometry")
                sphere, cube = geom.find("sphere"), geom.find("box")
                if sphere is not None:
                    radius = float(_attr(sphere, "radius"))
                    pad = (x, radius)
                elif cube is not None:
                    sx, sy, _ = (float(t) for t in _attr(cube, "size").split())
                    radius = 0.5 * math.hypot(sx, sy)  # a circle round the body's footprint
                else:
                    continue
                bodies.append((index, x, radius))
    except (KeyError, AttributeError) as exc:
        raise DataError(f"{arm_file}: a link's collision geometry lacks {exc}") from None
    if pad == (0.0, 0.0):
        raise DataError(f"{arm_file}: the hand link has no spherical fingertip pad")
    mount = box.find("joint/origin")
    yaw = float((mount.get("rpy", "0 0 0") if mount is not None else "0 0 0").split()[2])
    walls = [_xyz(c.find("origin")) for c in box.iter("collision")]
    try:
        sizes = [
            tuple(float(t) for t in _attr(_child(c, "geometry/box"), "size").split())
            for c in box.iter("collision")
        ]
    except AttributeError as exc:
        raise DataError(f"{box_file}: a wall's collision box lacks {exc}") from None
    side = [(abs(o[1]) - s[1] / 2, o, s) for o, s in zip(walls, sizes) if abs(o[1]) > 1e-6]
    rear = [o[0] - s[0] / 2 for o, s in zip(walls, sizes) if abs(o[1]) < 1e-6 and s[2] > s[0]]
    if not side or not rear:
        raise DataError(f"{box_file}: expected a rear wall and two side walls")
    wall_v = min(w for w, _, _ in side)
    _, o, s = side[0]
    return ArmGeometry(
        links=(lengths[0], lengths[1], lengths[2], pad[0]),
        pad_radius=pad[1],
        bodies=tuple(bodies),
        box_yaw=yaw,
        wall_v=wall_v,
        rear_u=min(rear),
        front_u=o[0] - s[0] / 2,
        height=height,
    )


def joint_angles(position_raw) -> tuple[float, ...]:
    """Present Positions (raw) -> box-frame joint angles (rad, see the module doc)."""
    centre = (SHOULDER_CENTRE_RAW, 512, 512, 512)
    return tuple((p - c) * RAD_PER_UNIT for p, c in zip(position_raw, centre))


def joint_frames(q, geom: ArmGeometry) -> list[tuple[float, float, float]]:
    """(u, v, heading) of each joint axis and of the pad centre, shoulder first."""
    u = v = 0.0
    heading = 0.0
    frames = []
    for i in range(N_JOINTS):
        heading += q[i]
        frames.append((u, v, heading))
        u += geom.links[i] * math.cos(heading)
        v += geom.links[i] * math.sin(heading)
    frames.append((u, v, heading))
    return frames


def tip(q, geom: ArmGeometry) -> tuple[float, float]:
    """The fingertip pad centre (u, v), m."""
    u, v, _ = joint_frames(q, geom)[-1]
    return (u, v)


def tips(q: np.ndarray, geom: ArmGeometry) -> np.ndarray:
    """Vectorised ``tip``: joint angles (n, 4) -> pad centres (n, 2)."""
    heading = np.cumsum(np.asarray(q, dtype=float), axis=1)
    lengths = np.asarray(geom.links)
    return np.column_stack(
        ((lengths * np.cos(heading)).sum(axis=1), (lengths * np.sin(heading)).sum(axis=1))
    )


def body_points(q, geom: ArmGeometry) -> list[tuple[float, float, float]]:
    """(u, v, radius) of every part that can touch a wall (servo bodies, the pad)."""
    frames = joint_frames(q, geom)
    out = []
    for link, along, radius in geom.bodies:
        u, v, h = frames[link]
        out.append((u + along * math.cos(h), v + along * math.sin(h), radius))
    return out


def outer_edge(q, geom: ArmGeometry) -> tuple[float, tuple[float, ...]]:
    """The arm's lateral extent: ``(edge_v, rates)``. ``edge_v`` (m) is the outer edge of
    whichever part (a servo body or the pad) reaches furthest to either side; ``rates[j]``
    (m/rad) is how fast joint ``j`` turning CCW moves that edge across the box (0 for the
    joints beyond that part). Needs the arm only, not where the walls are."""
    frames = joint_frames(q, geom)
    best: tuple[float, int, float] | None = None
    for link, along, radius in geom.bodies:
        u, v, h = frames[link]
        pu, pv = u + along * math.cos(h), v + along * math.sin(h)
        edge = pv + radius if pv >= 0.0 else pv - radius
        if best is None or abs(edge) > abs(best[0]):
            best = (edge, link, pu)
    assert best is not None  # arm_geometry always finds the pad
    edge, link, pu = best
    # turning joint j by d(theta) moves a point by d(theta) x (its offset from joint j)
    rates = tuple(pu - frames[j][0] if j <= link else 0.0 for j in range(N_JOINTS))
    return edge, rates


def wall_clearance(q, geom: ArmGeometry) -> float:
    """Smallest gap (m) between any part and a side wall; < 0 means it is in the wall."""
    return min(geom.wall_v - abs(v) - r for _, v, r in body_points(q, geom))


def within_limits(q) -> bool:
    return all(abs(a) <= JOINT_LIMIT_RAD for a in q[1:]) and abs(q[0]) <= JOINT_LIMIT_RAD


def two_joint_ik(
    q, first: int, second: int, target: tuple[float, float], geom: ArmGeometry
) -> list[tuple[float, ...]]:
    """Postures that put the pad on ``target`` moving only joints ``first`` < ``second``.

    The chain from ``first`` to ``second`` and from ``second`` to the pad is rigid with the
    other joints held, so this is a two-link arm: zero, one or two solutions.
    """
    frames = joint_frames(q, geom)
    pu, pv, _ = frames[first]
    # the pad in the frame of joint `second`, the rest held: a fixed vector from that joint
    su, sv, sh = frames[second]
    tu, tv = tip(q, geom)
    c, s = math.cos(-sh), math.sin(-sh)
    b_local = (c * (tu - su) - s * (tv - sv), s * (tu - su) + c * (tv - sv))
    # joint `second` in the frame of joint `first`
    fh = frames[first][2]
    c1, s1 = math.cos(-fh), math.sin(-fh)
    a_local = (c1 * (su - pu) - s1 * (sv - pv), s1 * (su - pu) + c1 * (sv - pv))
    la, lb = math.hypot(*a_local), math.hypot(*b_local)
    du, dv = target[0] - pu, target[1] - pv
    d = math.hypot(du, dv)
    if la < 1e-9 or lb < 1e-9 or d > la + lb or d < abs(la - lb):
        return []
    # angle at joint `second` between the two links (law of cosines), both bends
    cos_b = (d * d - la * la - lb * lb) / (2 * la * lb)
    cos_b = max(-1.0, min(1.0, cos_b))
    out = []
    for bend in {math.acos(cos_b), -math.acos(cos_b)}:
        # heading of link a (world) so that a + R(bend) b reaches the target
        k1 = la + lb * math.cos(bend)
        k2 = lb * math.sin(bend)
        heading_a = math.atan2(dv, du) - math.atan2(k2, k1)
        # offsets of the rigid parts: link a's own direction, b's direction at bend 0
        off_a = math.atan2(a_local[1], a_local[0])
        off_b = math.atan2(b_local[1], b_local[0])
        new = list(q)
        prev_heading = frames[first][2] - q[first]
        new[first] = heading_a - off_a - prev_heading
        # heading of joint `second`'s frame so that its b vector points at heading_a + bend
        heading_second = heading_a + bend - off_b
        frames_new = joint_frames(new, geom)
        new[second] = q[second] + heading_second - frames_new[second][2]
        new = [math.atan2(math.sin(a), math.cos(a)) for a in new]
        out.append(tuple(new))
    return out


def wrap(angle: float) -> float:
    return math.atan2(math.sin(angle), math.cos(angle))
