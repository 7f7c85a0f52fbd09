"""Scene files (DESIGN.md): parsing and validation with errors that name the offending key.

Files a scene names (a robot's URDF and SRDF, a mesh, a point cloud) are relative to the scene
file's directory. A scene that did not come from a file (``parse_scene`` without ``base_dir``, e.g.
one a network client sent) cannot name files: nothing is read from a path a client chose.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from .errors import EstripError, SceneError, shown
from .joints import default_locked, locked_mask
from .meshes import load_mesh, load_points, points_geometry
from .obstacles import SHAPES, Obstacle
from .params import StripParams
from .plan import check_path
from .robot import DEFAULT_ROBOT, Robot, RobotSpec, load_robot
from .strip import ElasticStrip
from .task import TaskSpec

_TOP_KEYS = {
    "robot",
    "path",
    "n_configs",
    "task",
    "gains",
    "execute",
    "obstacles",
    "duration",
    "dt",
    "updates_per_step",
    "name",
    "description",
    "locked_joints",
}
#: Keys each shape allows, and those it requires (``points`` needs ``points`` or ``file``).
_SHAPE_KEYS = {
    "sphere": {"radius"},
    "box": {"size"},
    "capsule": {"radius", "length"},
    "cylinder": {"radius", "length"},
    "mesh": {"file", "scale"},
    "points": {"points", "file", "radius"},
}
_REQUIRED = {**_SHAPE_KEYS, "mesh": {"file"}, "points": {"radius"}}
_OBSTACLE_COMMON = {"name", "shape", "position", "wxyz", "motion"}

#: A scene file larger than this is refused unread [bytes] (the shipped ones are a few kB).
MAX_SCENE_BYTES = 16 * 1024 * 1024

#: At most this many strip updates in a headless run (``duration / dt * updates_per_step``).
MAX_UPDATES = 10_000_000

#: ``gains.max_configs`` (and so ``n_configs``) at most this (a strip of 128 is the default).
MAX_CONFIGS = 4096

#: Obstacle names at most this long.
MAX_NAME = 64

#: Obstacle positions, sizes and keyframe positions at most this large [m] (beyond it the
#: distance computations overflow long before a float does).
LENGTH_LIMIT = 1e3

#: Gains at most this large (the sliders go to 10 or 50; 1e100 makes the update singular).
GAIN_LIMIT = 1e6


@dataclass(frozen=True)
class Scene:
    """A validated scene.

    Attributes:
        robot: robot name, or the files it is built from (``load_robot`` takes either).
        path: joint-space waypoints of the planned path, shape (K, nq).
        n_configs: initial number of strip configurations.
        task: what the strip keeps while it deforms (mode, frame, posture).
        params: strip gains and limits (the file's ``gains``, validated).
        execute_speed: execution speed along the strip [joint-space units/s]; 0 deforms in place.
        obstacles: the obstacles, with their keyframed motion.
        duration: simulated time of a headless run [s].
        dt: time step of a headless run [s]; each step runs ``updates_per_step`` updates.
        updates_per_step: strip updates per time step.
        name: a label (the file stem by default).
        locked_joints: joints held at their planned values (the scene's ``locked_joints`` and
            the robot mapping's), checked against the robot's joints; the strip holds the
            robot's gripper joints (fingers) as well, always.
    """

    robot: str | RobotSpec
    path: np.ndarray
    n_configs: int = 24
    task: TaskSpec = field(default_factory=TaskSpec)
    params: StripParams = field(default_factory=StripParams)
    execute_speed: float = 0.0
    obstacles: tuple[Obstacle, ...] = ()
    duration: float = 6.0
    dt: float = 0.02
    updates_per_step: int = 5
    name: str = "scene"
    description: str = ""
    locked_joints: tuple[str, ...] = ()

    @property
    def robot_json(self) -> str | dict[str, Any]:
        """``robot`` as a scene or result file writes it: the name, or the mapping of files."""
        return self.robot.to_dict() if isinstance(self.robot, RobotSpec) else self.robot

    def make_strip(self, robot: Robot | None = None) -> ElasticStrip:
        """The scene's strip: its plan sampled with ``n_configs`` configurations, its gains and task.

        Args:
            robot: the scene's robot, already loaded (None: ``load_robot(self.robot)``).
        """
        robot = robot if robot is not None else load_robot(self.robot)
        held = dict.fromkeys([*default_locked(robot, self.path), *self.locked_joints])  # still fingers are held
        return ElasticStrip(
            robot, self.path, self.n_configs, self.params, task=self.task.build(robot), locked_joints=list(held)
        )

    def with_locked_joints(self, robot: Robot, names: Sequence[str]) -> Scene:
        """This scene with the joints ``names`` of ``robot`` (this scene's robot, loaded) locked
        instead of its own: checked now, before any strip is built (the app's control).

        Raises:
            SceneError: a name that is not a joint of the robot, or a joint the plan moves.
        """
        names = tuple(dict.fromkeys(names))
        locked_mask(robot, self.path, [*default_locked(robot, self.path), *names])
        return replace(self, locked_joints=names)

    def to_dict(self) -> dict[str, Any]:
        """The scene as a JSON-ready dict in the file format (round-trips through ``parse_scene``; the
        files it names are written as absolute paths, so any ``base_dir`` reads them back)."""
        obstacles = []
        for o in self.obstacles:
            d: dict[str, Any] = {"name": o.name, "shape": o.shape}
            if o.shape == "box":
                d["size"] = o.size.tolist()
            elif o.shape == "mesh":
                d["file"] = o.mesh_or_cloud.source
                d["scale"] = o.scale.tolist()
            else:
                d["radius"] = o.radius
            if o.shape == "points":
                if o.mesh_or_cloud.source == "inline":
                    d["points"] = o.mesh_or_cloud.vertices.tolist()
                else:
                    d["file"] = o.mesh_or_cloud.source
            if o.shape in ("capsule", "cylinder"):
                d["length"] = o.length
            d["position"] = o.position.tolist()
            d["wxyz"] = o.wxyz.tolist()
            if o.motion is not None:
                d["motion"] = o.motion.tolist()
            obstacles.append(d)
        gains = {k: getattr(self.params, k) for k in StripParams.names()}
        out = {
            "name": self.name,
            "description": self.description,
            "robot": self.robot_json,
            "path": self.path.tolist(),
            "n_configs": self.n_configs,
            "task": self.task.to_dict(),
            "gains": gains,
            "execute": {"speed": self.execute_speed},
            "obstacles": obstacles,
            "duration": self.duration,
            "dt": self.dt,
            "updates_per_step": self.updates_per_step,
        }
        if self.locked_joints:
            out["locked_joints"] = list(self.locked_joints)
        return out


def _number(key: str, v: Any, *, positive: bool = False, nonneg: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise SceneError(f"{key} must be a number, got {type(v).__name__}")
    try:
        v = float(v)
    except OverflowError:  # an integer beyond any float (JSON allows them)
        raise SceneError(f"{key} must be finite, got an integer of {v.bit_length()} bits") from None
    if not math.isfinite(v):
        raise SceneError(f"{key} must be finite, got {v!r}")
    if positive and v <= 0:
        raise SceneError(f"{key} must be > 0, got {v!r}")
    if nonneg and v < 0:
        raise SceneError(f"{key} must be >= 0, got {v!r}")
    return float(v)


def _bounded(key: str, v: Any, limit: float, unit: str = "") -> None:
    """Raise SceneError unless every element of ``v`` is at most ``limit`` in magnitude."""
    if np.max(np.abs(v)) > limit:
        raise SceneError(f"{key} must be at most {limit:g}{unit} in magnitude, got {np.max(np.abs(v)):.3g}")


def _integer(key: str, v: Any, low: int, high: int | None = None) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise SceneError(f"{key} must be an integer, got {type(v).__name__}")
    if v < low:
        raise SceneError(f"{key} must be >= {low}, got {v if v > -(10**30) else 'a huge negative number'}")
    if high is not None and v > high:
        raise SceneError(f"{key} must be <= {high}, got {v if v < 10**30 else 'a huge number'}")
    return v


def _vector(key: str, v: Any, n: int | None = None) -> np.ndarray:
    if not isinstance(v, list) or (n is not None and len(v) != n):
        raise SceneError(f"{key} must be a list of {n if n is not None else ''} numbers".replace("  ", " "))
    return np.array([_number(f"{key}[{i}]", x) for i, x in enumerate(v)])


def _object(key: str, v: Any) -> dict:
    if not isinstance(v, dict):
        raise SceneError(f"{key} must be an object, got {type(v).__name__}")
    return v


def _unknown(where: str, d: dict, allowed: set[str]) -> None:
    extra = sorted(set(d) - allowed)
    if extra:
        raise SceneError(f"unknown key {where}{shown(extra[0])} (allowed: {', '.join(sorted(allowed))})")


def _file(key: str, v: Any, base_dir: Path | None) -> Path:
    """A file a scene names, relative to the scene file's directory."""
    if not isinstance(v, str) or not v:
        raise SceneError(f"{key} must be a file name, got {shown(v)}")
    if base_dir is None:
        raise SceneError(f"{key}: only a scene read from a file can name files")
    return base_dir / v


def _scale(key: str, v: Any) -> np.ndarray:
    scale = np.full(3, _number(key, v)) if not isinstance(v, list) else _vector(key, v, 3)
    if np.any(scale <= 0) or np.max(scale) > LENGTH_LIMIT:
        raise SceneError(f"{key} must be > 0 and at most {LENGTH_LIMIT:g}, got {shown(v)}")
    return scale


def _geometry(where: str, shape: str, d: dict, base_dir: Path | None) -> dict[str, Any]:
    """The geometry keys of a mesh or point cloud: the file read (or the inline points)."""
    if shape == "mesh":
        scale = _scale(f"{where}.scale", d.get("scale", 1.0))
        path = _file(f"{where}.file", d["file"], base_dir)
        return {"geometry": _read(f"{where}.file", load_mesh, path, tuple(scale)), "scale": scale}
    if ("points" in d) == ("file" in d):
        raise SceneError(f"{where} (points) needs exactly one of 'points' and 'file'")
    if "file" in d:
        return {"geometry": _read(f"{where}.file", load_points, _file(f"{where}.file", d["file"], base_dir))}
    raw = d["points"]
    if not isinstance(raw, list) or not raw:
        raise SceneError(f"{where}.points must be a non-empty list of [x, y, z] points")
    pts = np.array([_vector(f"{where}.points[{k}]", p, 3) for k, p in enumerate(raw)])
    return {"geometry": _read(f"{where}.points", points_geometry, pts)}


def _read(key: str, reader, *args):
    """``reader(*args)``, its SceneError prefixed with the scene key."""
    try:
        return reader(*args)
    except SceneError as exc:
        raise SceneError(f"{key}: {exc}") from None


def _obstacle(i: int, d: Any, base_dir: Path | None = None) -> Obstacle:
    where = f"obstacles[{i}]"
    d = _object(where, d)
    shape = d.get("shape")
    if shape not in SHAPES:
        raise SceneError(f"{where}.shape must be one of {', '.join(SHAPES)}, got {shown(shape)}")
    _unknown(f"in {where}: ", d, _OBSTACLE_COMMON | _SHAPE_KEYS[shape])
    for key in ("name", "position", *sorted(_REQUIRED[shape])):
        if key not in d:
            raise SceneError(f"{where} ({shape}) lacks {key!r}")
    name = d["name"]
    if not isinstance(name, str) or not name:
        raise SceneError(f"{where}.name must be a non-empty string")
    if len(name) > MAX_NAME or "/" in name:  # the app draws it as the scene node /obstacles/<name>
        raise SceneError(f"{where}.name must have at most {MAX_NAME} characters and no '/', got {shown(name)}")
    kwargs: dict[str, Any] = {"name": name, "shape": shape, "position": _vector(f"{where}.position", d["position"], 3)}
    if "wxyz" in d:
        kwargs["wxyz"] = _vector(f"{where}.wxyz", d["wxyz"], 4)
    if shape == "box":
        kwargs["size"] = _vector(f"{where}.size", d["size"], 3)
        if np.any(kwargs["size"] <= 0):
            raise SceneError(f"{where}.size must be > 0 in every axis, got {d['size']}")
    elif shape != "mesh":
        kwargs["radius"] = _number(f"{where}.radius", d["radius"], positive=True)
    if shape in ("mesh", "points"):
        kwargs.update(_geometry(where, shape, d, base_dir))
    if shape in ("capsule", "cylinder"):
        kwargs["length"] = _number(f"{where}.length", d["length"], positive=shape == "cylinder", nonneg=True)
    if "motion" in d:
        frames = d["motion"]
        if not isinstance(frames, list) or not frames:
            raise SceneError(f"{where}.motion must be a non-empty list of [t, x, y, z] keyframes")
        kwargs["motion"] = np.array([_vector(f"{where}.motion[{k}]", f, 4) for k, f in enumerate(frames)])
        _bounded(f"{where}.motion positions", kwargs["motion"][:, 1:], LENGTH_LIMIT, " m")
    for key in ("position", "size", "radius", "length"):
        if key in kwargs:
            _bounded(f"{where}.{key}", kwargs[key], LENGTH_LIMIT, " m")
    return Obstacle(**kwargs)


def _task(task: dict, robot: Robot) -> TaskSpec:
    """``task`` of a scene file, checked against ``robot`` (its frame, its posture's length and limits)."""
    _unknown("in task: ", task, {"mode", "frame", "posture"})
    posture = task.get("posture", "plan")
    if isinstance(posture, list):
        posture = tuple(_vector("task.posture", posture, robot.nq))
    elif not isinstance(posture, str) or posture not in ("plan", "nominal"):
        raise SceneError(
            f"task.posture must be 'plan', 'nominal' or a list of {robot.nq} numbers, got {shown(posture)}"
        )
    spec = TaskSpec(mode=task.get("mode", "free"), frame=task.get("frame"), posture=posture)
    spec.build(robot)  # the frame exists, the posture fits, a base task has a base
    return spec


def _robot(value: Any, base_dir: Path | None) -> tuple[str | RobotSpec, Robot]:
    """The scene's ``robot``: a name or a mapping of files (DESIGN.md "Extensions")."""
    try:
        if isinstance(value, dict):
            if base_dir is None:
                raise SceneError("robot: only a scene read from a file can name a robot's files")
            spec: str | RobotSpec = RobotSpec.from_mapping(value, base_dir)
        elif isinstance(value, str):
            spec = value
        else:
            raise SceneError(f"robot must be a name or a mapping of files, got {type(value).__name__}")
        return spec, load_robot(spec)
    except EstripError as exc:
        raise SceneError(str(exc)) from None


def _locked_joints(data: dict, spec: str | RobotSpec, robot: Robot) -> tuple[str, ...]:
    """The scene's ``locked_joints`` after the robot mapping's, each a joint of the robot."""
    raw = data.get("locked_joints", [])
    if not isinstance(raw, list) or not all(isinstance(j, str) for j in raw):
        raise SceneError("locked_joints must be a list of joint names")
    names = robot.joint_names
    for j in raw:
        if j not in names:
            raise SceneError(
                f"locked_joints: robot {robot.name} has no joint {shown(j)} (its joints: {', '.join(names)})"
            )
    own = spec.locked_joints if isinstance(spec, RobotSpec) else ()
    return tuple(dict.fromkeys([*own, *raw]))


def parse_scene(data: Any, name: str = "scene", base_dir: str | Path | None = None) -> Scene:
    """Validate a scene given as parsed JSON. Raises SceneError naming the bad key.

    Args:
        base_dir: the scene file's directory, which the files it names are relative to; None
            (a scene that is not a file on disk): naming a file is an error.
    """
    data = _object("scene", data)
    _unknown("", data, _TOP_KEYS)
    base = Path(base_dir).resolve() if base_dir is not None else None
    robot_name, robot = _robot(data.get("robot", DEFAULT_ROBOT), base)
    if "path" not in data:
        raise SceneError("scene lacks 'path'")
    raw = data["path"]
    if not isinstance(raw, list) or len(raw) < 2:
        raise SceneError("path must be a list of at least 2 waypoints")
    path = []
    for k, w in enumerate(raw):
        if not isinstance(w, list) or len(w) != robot.nq:
            got = len(w) if isinstance(w, list) else type(w).__name__
            raise SceneError(f"path[{k}] must have {robot.nq} joint values for robot {robot.name}, got {got}")
        path.append(_vector(f"path[{k}]", w))
    path_arr = check_path(robot, path)

    n_configs = _integer("n_configs", data.get("n_configs", 24), 2, MAX_CONFIGS)
    task = _task(_object("task", data.get("task", {"mode": "free"})), robot)
    gains = _object("gains", data.get("gains", {}))
    _unknown("in gains: ", gains, set(StripParams.names()))
    for k, v in gains.items():
        if k in StripParams.integer_names():
            _integer(f"gains.{k}", v, 0, MAX_CONFIGS if k.endswith("configs") else None)
        else:
            _bounded(f"gains.{k}", _number(f"gains.{k}", v), GAIN_LIMIT)
    gains = {"min_configs": min(n_configs, StripParams.max_configs), **gains}
    try:
        params = StripParams(**gains)
    except EstripError as exc:
        raise SceneError(f"gains: {exc}") from None
    execute = _object("execute", data.get("execute", {}))
    _unknown("in execute: ", execute, {"speed"})
    speed = _number("execute.speed", execute.get("speed", 0.0), nonneg=True)
    raw_obs = data.get("obstacles", [])
    if not isinstance(raw_obs, list):
        raise SceneError("obstacles must be a list")
    if n_configs > params.max_configs:
        raise SceneError(f"n_configs ({n_configs}) must not exceed gains.max_configs ({params.max_configs})")
    obstacles = tuple(_obstacle(i, o, base) for i, o in enumerate(raw_obs))
    locked = _locked_joints(data, robot_name, robot)
    names = [o.name for o in obstacles]
    if len(set(names)) != len(names):
        raise SceneError(
            f"obstacle names must be unique, {shown(sorted(n for n in names if names.count(n) > 1)[0])} repeats"
        )
    for key in ("name", "description"):
        if key in data and not isinstance(data[key], str):
            raise SceneError(f"{key} must be a string")
    duration = _number("duration", data.get("duration", 6.0), positive=True)
    dt = _number("dt", data.get("dt", 0.02), positive=True)
    updates_per_step = _integer("updates_per_step", data.get("updates_per_step", 5), 1, MAX_UPDATES)
    updates = (duration / dt) * updates_per_step  # runner: round(duration / dt) steps (inf if dt is tiny)
    if not updates <= MAX_UPDATES:
        raise SceneError(
            f"duration / dt * updates_per_step must be at most {MAX_UPDATES} updates, got {updates:.3g}"
            f" (duration {duration:g}, dt {dt:g}, updates_per_step {updates_per_step})"
        )
    return Scene(
        robot=robot_name,
        path=path_arr,
        n_configs=n_configs,
        task=task,
        params=params,
        execute_speed=speed,
        obstacles=obstacles,
        duration=duration,
        dt=dt,
        updates_per_step=updates_per_step,
        name=data.get("name", name),
        description=data.get("description", ""),
        locked_joints=locked,
    )


def load_scene(path: str | Path) -> Scene:
    """Read and validate a scene file. Raises SceneError for unreadable or malformed files."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            raw = f.read(MAX_SCENE_BYTES + 1)  # bounded: a huge file or an endless device is not read whole
    except OSError as exc:
        raise SceneError(f"cannot read scene {str(path)!r}: {exc.strerror or exc}") from None
    if len(raw) > MAX_SCENE_BYTES:
        raise SceneError(f"{path.name}: larger than {MAX_SCENE_BYTES // 2**20} MiB, not a scene file")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise SceneError(f"{path.name}: not UTF-8 text (byte {exc.start} is {raw[exc.start]:#04x})") from None
    try:
        data = json.loads(text, parse_constant=lambda c: float(c))
    except json.JSONDecodeError as exc:
        raise SceneError(f"{path.name}: not valid JSON ({exc.msg} at line {exc.lineno} column {exc.colno})") from None
    except RecursionError:
        raise SceneError(f"{path.name}: not a scene (JSON nested too deeply)") from None
    except ValueError as exc:  # e.g. an integer of more than 4300 digits
        raise SceneError(f"{path.name}: not valid JSON ({str(exc).split(':')[0]})") from None
    return parse_scene(data, name=path.stem, base_dir=path.parent)


def shipped_scenes_dir() -> Path:
    """Where the shipped scenes are: ``estrip_core/scenes`` in an installed wheel (package data,
    see pyproject.toml), else ``static/scenes`` of the source tree (the repo, an editable install)."""
    here = Path(__file__).resolve().parent
    packaged = here / "scenes"
    return packaged if packaged.is_dir() else here.parent / "static" / "scenes"


def shipped_scenes() -> dict[str, Path]:
    """The scene presets shipped in ``static/scenes`` (found by :func:`shipped_scenes_dir`), by name."""
    return {p.stem: p for p in sorted(shipped_scenes_dir().glob("*.json"))}
