"""Build the shipped environment files (run from the repository: ``python static/build_environments.py``).

- ``table.stl``: a table, 1.2 x 0.7 m, 0.74 m high (a top and four round legs), its origin on the
  floor under the table's centre.
- ``shelf.glb``: a shelf, 1.0 m wide, 0.4 m deep, 1.6 m high (two sides, a back, four boards),
  as a glTF scene of its parts with their own transforms; origin on the floor at its centre.
- ``shelf_camera.npy``: 30 000 points (float32, N x 3, world frame) that a depth camera beside the
  robot's drive sees of a cabinet, boards, a bin and a ball (``estrip_core.synthetic``).

The files are committed; this script is how they were made (deterministic).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from estrip_core.synthetic import shelf_points

HERE = Path(__file__).resolve().parent / "environments"


def table() -> trimesh.Trimesh:
    top = trimesh.creation.box((1.2, 0.7, 0.04), trimesh.transformations.translation_matrix((0, 0, 0.72)))
    legs = [
        trimesh.creation.cylinder(0.03, 0.70, sections=24, transform=trimesh.transformations.translation_matrix(c))
        for c in [(sx * 0.54, sy * 0.29, 0.35) for sx in (-1, 1) for sy in (-1, 1)]
    ]
    return trimesh.util.concatenate([top, *legs])


def shelf() -> trimesh.Scene:
    scene = trimesh.Scene()
    width, depth, height, t = 1.0, 0.4, 1.6, 0.02
    parts = {
        "side_left": ((t, depth, height), (-(width - t) / 2, 0, height / 2)),
        "side_right": ((t, depth, height), ((width - t) / 2, 0, height / 2)),
        "back": ((width, t, height), (0, (depth - t) / 2, height / 2)),
    }
    for k, z in enumerate((0.05, 0.55, 1.05, 1.58)):
        parts[f"board_{k}"] = ((width - 2 * t, depth - t, t), (0, -t / 2, z))
    for name, (size, centre) in parts.items():
        # Each part a unit box placed by its node's transform: the GLB keeps the transforms.
        box = trimesh.creation.box(size)
        placed = trimesh.transformations.translation_matrix(centre)
        scene.add_geometry(box, node_name=name, geom_name=name, transform=placed)
    return scene


def main() -> None:
    table().export(HERE / "table.stl")
    shelf().export(HERE / "shelf.glb")
    np.save(HERE / "shelf_camera.npy", shelf_points(30_000, seed=1).astype(np.float32))


if __name__ == "__main__":
    main()
