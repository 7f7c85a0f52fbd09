"""Which pairs of a robot's bodies are checked for self-collision: the ecosystem's way.

Every pair of collision geometries on different joints is a candidate (``addAllCollisionPairs``).
With an SRDF (MoveIt's semantic description, which example-robot-data ships for most of its
robots) the pairs it disables are removed (``removeCollisionPairs``), as the example-robot-data
loaders do. Without one, the pairs of *adjacent* bodies are removed: bodies on the same joint, or
on a joint and its parent joint (the links a joint connects, which touch at it by design). Either
way, and for the bodies the SRDF cannot know of (the mobile base this package adds), pairs that
are already in contact in the reference posture are removed too: a pair touching there would
make every configuration near it invalid (z1's model lists its gripper stator and mover, which
always touch), and MoveIt's setup assistant disables such pairs for the same reason.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin


@dataclass(frozen=True)
class SelfPairs:
    """How a robot's self-collision pairs were chosen.

    Attributes:
        source: ``"srdf"`` (the SRDF's disabled pairs removed) or ``"adjacency"`` (all pairs but
            adjacent bodies').
        count: pairs checked.
        touching: pairs removed because they touch in the reference posture (geometry names).
    """

    source: str
    count: int
    touching: tuple[tuple[str, str], ...] = ()


def adjacent(model: pin.Model, geom: pin.GeometryModel, a: int, b: int) -> bool:
    """Are geometries a and b on the same joint, or on a joint and its parent?"""
    ja, jb = geom.geometryObjects[a].parentJoint, geom.geometryObjects[b].parentJoint
    return ja == jb or model.parents[ja] == jb or model.parents[jb] == ja


def choose_pairs(
    model: pin.Model,
    geom: pin.GeometryModel,
    q_ref: np.ndarray,
    srdf_xml: str | None = None,
    added: frozenset[int] = frozenset(),
) -> SelfPairs:
    """Set the collision pairs of ``geom`` (in place) as the module docstring says.

    Args:
        q_ref: the reference posture, shape (nq,).
        srdf_xml: the SRDF's text, or None.
        added: geometries the SRDF does not describe (the mobile base): their adjacent pairs
            are removed as without an SRDF.
    """
    geom.removeAllCollisionPairs()
    geom.addAllCollisionPairs()
    if srdf_xml is not None:
        pin.removeCollisionPairsFromXML(model, geom, srdf_xml, False)
    # Pairs as plain indices: the elements of ``collisionPairs`` are views into a vector that
    # shifts as pairs are removed.
    pairs = [(p.first, p.second) for p in geom.collisionPairs]
    for a, b in pairs:
        if (srdf_xml is None or a in added or b in added) and adjacent(model, geom, a, b):
            geom.removeCollisionPair(pin.CollisionPair(a, b))
    pairs = [(p.first, p.second) for p in geom.collisionPairs]
    data, gdata = model.createData(), pin.GeometryData(geom)
    pin.computeCollisions(model, data, geom, gdata, np.asarray(q_ref, dtype=float), False)
    touching = [pair for pair, r in zip(pairs, gdata.collisionResults, strict=True) if r.isCollision()]
    for a, b in touching:
        geom.removeCollisionPair(pin.CollisionPair(a, b))
    names = tuple((geom.geometryObjects[a].name, geom.geometryObjects[b].name) for a, b in touching)
    return SelfPairs("srdf" if srdf_xml is not None else "adjacency", len(geom.collisionPairs), names)
