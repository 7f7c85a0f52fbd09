"""Result files (DESIGN.md "Result file"), read back: for replays (the app) and plots (``estrip plot``).

``estrip run SCENE --out RESULT`` writes every step's strip (its configurations), the robot's
configuration and the obstacles' poses, with the step's status and numbers. It also writes the
scene it was run from (the additive key ``scene``, in the scene file format with absolute file
paths), so that a replay can draw the obstacles' shapes. What a result does not hold, the
protective hulls' bubbles and the connectedness of each pair, :class:`ResultReplay` recomputes
with the library's certifier, for one step at a time, in that step's world.

Reading is strict and bounded, like reading a scene file: a file larger than
:data:`MAX_RESULT_BYTES` is refused unread, and anything malformed raises :class:`ResultError`
with one line naming the key (``steps[12].configurations[3] ...``). Keys a reader does not know
are ignored: the result contract grows by adding keys.
"""

from __future__ import annotations

import json
import math
import os
import stat
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from .certificate import Certifier
from .errors import EstripError, shown
from .obstacles import Obstacle, ObstacleSet
from .robot import Robot, load_robot
from .scene import Scene, parse_scene, shipped_scenes_dir
from .status import Status
from .strip import StripState

#: A result file larger than this is refused unread [bytes] (a 30 s run of 24 configurations
#: is ~7 MB; the parsed numbers take about twice the file's size in memory).
MAX_RESULT_BYTES = 128 * 1024 * 1024


#: Joint values [m, rad] and obstacle positions [m] at most this large (a scene's own limit on lengths).
LIMIT = 1e3


class ResultError(EstripError):
    """A result file (or document) that is unreadable or malformed; the message names the key."""


def _frozen(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


@dataclass(frozen=True)
class ResultStep:
    """One step of a run, as the result file has it.

    Attributes:
        t: simulated time at the end of the step [s].
        status: the strip's status after the step's updates.
        valid: whether the whole strip was certified (every consecutive pair connected).
        configurations: the strip q_1..q_n, shape (n, nq) [m, rad] (read-only).
        robot_q: the robot's configuration, shape (nq,) (read-only).
        poses: per obstacle name, its pose in this step: position (3,) [m] and wxyz (4,).
        min_clearance: smallest spine-obstacle distance [m]; +inf without obstacles (null in the file).
        n_configs: number of configurations the step's update reported.
        update_ms: wall time of the step's last update [ms].
        task_error: end-effector task error [m], or None.
    """

    t: float
    status: Status
    valid: bool
    configurations: np.ndarray
    robot_q: np.ndarray
    poses: Mapping[str, tuple[np.ndarray, np.ndarray]]
    min_clearance: float
    n_configs: int
    update_ms: float
    task_error: float | None = None


@dataclass(frozen=True)
class RunResult:
    """A validated result file.

    Attributes:
        name: a label (the file's stem).
        robot: the robot as the file names it: a name, or the mapping of its files.
        joint_names: the robot's joint names, length nq.
        nq: configuration size.
        steps: the steps, in increasing time.
        summary: the file's summary, as written (read-only; empty when the file has none).
        scene: the scene the run came from (the file's ``scene``, or one given beside an older
            file), or None: then the run can be plotted but not replayed.
    """

    name: str
    robot: str | Mapping[str, Any]
    joint_names: tuple[str, ...]
    nq: int
    steps: tuple[ResultStep, ...]
    summary: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))
    scene: Scene | None = None

    @property
    def times(self) -> np.ndarray:
        """Step times [s], shape (n_steps,)."""
        return np.array([s.t for s in self.steps])

    @property
    def min_clearance(self) -> np.ndarray:
        """Min clearance per step [m] (+inf without obstacles), shape (n_steps,)."""
        return np.array([s.min_clearance for s in self.steps])

    @property
    def update_ms(self) -> np.ndarray:
        """Update time per step [ms], shape (n_steps,)."""
        return np.array([s.update_ms for s in self.steps])

    @property
    def n_configs(self) -> np.ndarray:
        """Configurations per step, shape (n_steps,)."""
        return np.array([s.n_configs for s in self.steps])

    @property
    def statuses(self) -> tuple[Status, ...]:
        return tuple(s.status for s in self.steps)

    @property
    def robot_label(self) -> str:
        """The robot's name, or its URDF's stem."""
        if isinstance(self.robot, str):
            return self.robot
        return ("mobile_" if self.robot.get("mobile") else "") + Path(str(self.robot.get("urdf", "robot"))).stem


# -- validation -------------------------------------------------------------------------------
def _number(key: str, v: Any, *, nonneg: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ResultError(f"{key} must be a number, got {type(v).__name__}")
    try:
        x = float(v)
    except OverflowError:
        raise ResultError(f"{key} must be finite, got an integer of {int(v).bit_length()} bits") from None
    if not math.isfinite(x):
        raise ResultError(f"{key} must be finite, got {v!r}")
    if nonneg and x < 0:
        raise ResultError(f"{key} must be >= 0, got {v!r}")
    return x


def _optional_number(key: str, v: Any) -> float | None:
    return None if v is None else _number(key, v)


def _array(key: str, v: Any, shape: tuple[int | None, ...], limit: float = LIMIT) -> np.ndarray:
    """A list (of lists) of finite numbers of ``shape`` (None: any length >= 1), each at most
    ``limit`` in magnitude, as a float array."""
    what = f"a list of {shape[-1]} numbers" if len(shape) == 1 else f"a list of lists of {shape[-1]} numbers"
    if not isinstance(v, list):
        raise ResultError(f"{key} must be {what}, got {type(v).__name__}")
    try:
        a = np.array(v)
    except (ValueError, TypeError, OverflowError):  # ragged lists, integers beyond int64
        raise ResultError(f"{key} must be {what}") from None
    if a.dtype.kind not in "iuf" or a.ndim != len(shape) or a.size == 0:
        raise ResultError(f"{key} must be {what}")
    for got, want in zip(a.shape, shape, strict=True):
        if want is not None and got != want:
            raise ResultError(f"{key} must be {what}, got shape {a.shape}")
    a = a.astype(float)
    if not np.all(np.isfinite(a)):
        raise ResultError(f"{key} must hold finite numbers (no NaN or infinity)")
    if np.max(np.abs(a)) > limit:
        raise ResultError(f"{key} must hold numbers of at most {limit:g} in magnitude, got {np.max(np.abs(a)):.3g}")
    return _frozen(a)


def _object(key: str, v: Any) -> dict:
    if not isinstance(v, dict):
        raise ResultError(f"{key} must be an object, got {type(v).__name__}")
    return v


def _require(key: str, d: dict, *names: str) -> None:
    for n in names:
        if n not in d:
            raise ResultError(f"{key} lacks {n!r}")


_STATUSES = {s.value: s for s in Status}


def _step(k: int, d: Any, nq: int, names: tuple[str, ...] | None) -> ResultStep:
    where = f"steps[{k}]"
    d = _object(where, d)
    _require(where, d, "t", "status", "valid", "configurations", "obstacles", "min_clearance", "update_ms")
    status = d["status"]
    if not isinstance(status, str) or status not in _STATUSES:
        raise ResultError(f"{where}.status must be one of {', '.join(_STATUSES)}, got {shown(status)}")
    if not isinstance(d["valid"], bool):
        raise ResultError(f"{where}.valid must be true or false, got {shown(d['valid'])}")
    Q = _array(f"{where}.configurations", d["configurations"], (None, nq))
    robot_q = _array(f"{where}.robot_q", d["robot_q"], (nq,)) if "robot_q" in d else Q[0]
    raw = d["obstacles"]
    if not isinstance(raw, list):
        raise ResultError(f"{where}.obstacles must be a list")
    poses: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for i, o in enumerate(raw):
        w = f"{where}.obstacles[{i}]"
        o = _object(w, o)
        _require(w, o, "name", "position")
        name = o["name"]
        if not isinstance(name, str) or not name:
            raise ResultError(f"{w}.name must be a non-empty string")
        if name in poses:
            raise ResultError(f"{w}.name {shown(name)} repeats")
        q = _array(f"{w}.wxyz", o["wxyz"], (4,)) if "wxyz" in o else np.array([1.0, 0.0, 0.0, 0.0])
        if np.linalg.norm(q) < 1e-9:
            raise ResultError(f"{w}.wxyz must not be zero")
        poses[name] = (_array(f"{w}.position", o["position"], (3,)), _frozen(q / np.linalg.norm(q)))
    if names is not None and set(poses) != set(names):
        missing = sorted(set(names) - set(poses))
        extra = sorted(set(poses) - set(names))
        detail = f"lacks {shown(missing[0])}" if missing else f"has {shown(extra[0])}, which the scene has not"
        raise ResultError(f"{where}.obstacles {detail} (the scene's obstacles: {', '.join(names) or 'none'})")
    n_configs = d.get("n_configs", len(Q))
    if isinstance(n_configs, bool) or not isinstance(n_configs, int) or n_configs < 1:
        raise ResultError(f"{where}.n_configs must be a positive integer, got {shown(n_configs)}")
    clearance = _optional_number(f"{where}.min_clearance", d["min_clearance"])
    return ResultStep(
        t=_number(f"{where}.t", d["t"]),
        status=_STATUSES[status],
        valid=d["valid"],
        configurations=Q,
        robot_q=robot_q,
        poses=MappingProxyType(poses),
        min_clearance=math.inf if clearance is None else clearance,
        n_configs=n_configs,
        update_ms=_number(f"{where}.update_ms", d["update_ms"], nonneg=True),
        task_error=_optional_number(f"{where}.task_error", d.get("task_error")),
    )


def _check_scene(scene: Scene, nq: int, joint_names: tuple[str, ...]) -> None:
    """The scene's robot must be the result's (same joints, in the same order)."""
    robot = load_robot(scene.robot)
    if robot.nq != nq or tuple(robot.joint_names) != joint_names:
        raise ResultError(
            f"the scene's robot {robot.name} (nq {robot.nq}) is not the result's (nq {nq}, joints "
            f"{', '.join(joint_names[:3])}{', ...' if len(joint_names) > 3 else ''})"
        )


def parse_result(
    data: Any,
    name: str = "result",
    base_dir: str | Path | None = None,
    scene: Scene | None = None,
    read_scene: bool = True,
) -> RunResult:
    """Validate a result document (parsed JSON). Raises ResultError naming the bad key.

    Args:
        name: a label for messages and the result.
        base_dir: the result file's directory: files its ``scene`` names (absolute when
            ``estrip run`` wrote them) resolve from there. None, for a document that is not a
            file on disk (an upload from a browser): its scene may name only the shipped
            environment files, by their names (:func:`environments_dir`), and no robot files.
        scene: the scene the run came from, for a result that carries none (an older file);
            given, it replaces the file's own. Checked against the result (robot joints,
            obstacle names).
        read_scene: False to skip the file's scene (a plot needs neither it nor the robot,
            and is then drawn even where the files the scene names have moved).
    """
    try:
        return _parse(data, name, base_dir, scene if read_scene else None, read_scene)
    except ResultError as exc:
        raise ResultError(f"{name}: {exc}") from None


def environments_dir() -> Path:
    """Where the shipped environments (meshes, point clouds) are: beside the shipped scenes."""
    return shipped_scenes_dir().parent / "environments"


def shipped_results() -> dict[str, Path]:
    """The result files shipped for replay (``static/replays``, package data ``estrip_core/replays``
    in a wheel, beside the shipped scenes and environments), by name."""
    return {p.stem: p for p in sorted((shipped_scenes_dir().parent / "replays").glob("*.json"))}


def _shipped_files_only(scene: Any) -> Any:
    """A copy of the scene document of a result that is not a file on disk (an upload), each file
    its obstacles name replaced by the shipped environment file of that name: the path read is
    always one of ours, never one a client chose. A robot's files cannot be named at all."""
    if not isinstance(scene, dict):
        return scene  # parse_scene says what is wrong
    if isinstance(scene.get("robot"), dict):
        raise ResultError("robot: a result that is not a file on disk cannot name a robot's files")
    shipped = {p.name: p for p in sorted(environments_dir().glob("*")) if p.is_file()}
    obstacles = scene.get("obstacles")
    if not isinstance(obstacles, list):
        return scene
    out = []
    for i, o in enumerate(obstacles):
        if isinstance(o, dict) and "file" in o:
            f = o["file"]
            base = f.replace("\\", "/").rsplit("/", 1)[-1] if isinstance(f, str) else None
            if base not in shipped:
                raise ResultError(
                    f"obstacles[{i}].file: a result that is not a file on disk may name only the shipped "
                    f"environments ({', '.join(shipped) or 'none'}), got {shown(f)}"
                )
            o = {**o, "file": str(shipped[base])}
        out.append(o)
    return {**scene, "obstacles": out}


def _parse(data: Any, name: str, base_dir: str | Path | None, scene: Scene | None, read_scene: bool) -> RunResult:
    data = _object("result", data)
    _require("result", data, "robot", "nq", "joint_names", "steps")
    nq = data["nq"]
    if isinstance(nq, bool) or not isinstance(nq, int) or not 1 <= nq <= 1000:
        raise ResultError(f"nq must be an integer in 1..1000, got {shown(nq)}")
    joints = data["joint_names"]
    if not isinstance(joints, list) or len(joints) != nq or not all(isinstance(j, str) for j in joints):
        raise ResultError(f"joint_names must be a list of {nq} names")
    robot = data["robot"]
    if not isinstance(robot, (str, dict)) or not robot:
        raise ResultError(f"robot must be a name or a mapping of files, got {shown(robot)}")
    if scene is None and read_scene and "scene" in data:
        try:
            if base_dir is None:
                scene = parse_scene(_shipped_files_only(data["scene"]), name=name, base_dir=environments_dir())
            else:
                scene = parse_scene(data["scene"], name=name, base_dir=base_dir)
        except EstripError as exc:
            raise ResultError(f"scene: {exc}") from None
    if scene is not None:
        _check_scene(scene, nq, tuple(joints))
    names = tuple(o.name for o in scene.obstacles) if scene is not None else None
    raw = data["steps"]
    if not isinstance(raw, list) or not raw:
        raise ResultError("steps must be a non-empty list")
    steps = tuple(_step(k, s, nq, names) for k, s in enumerate(raw))
    for k in range(1, len(steps)):
        if not steps[k].t > steps[k - 1].t:
            raise ResultError(f"steps[{k}].t ({steps[k].t:g}) must be later than steps[{k - 1}].t")
    summary = data.get("summary", {})
    _object("summary", summary)
    return RunResult(
        name=name,
        robot=robot if isinstance(robot, str) else MappingProxyType(dict(robot)),
        joint_names=tuple(joints),
        nq=nq,
        steps=steps,
        summary=MappingProxyType(dict(summary)),
        scene=scene,
    )


def decode_result(raw: bytes, name: str = "result") -> Any:
    """Result bytes as parsed JSON (bounded, UTF-8). Raises ResultError saying what is wrong."""
    if len(raw) > MAX_RESULT_BYTES:
        raise ResultError(f"{name}: larger than {MAX_RESULT_BYTES // 2**20} MiB, not a result file")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ResultError(f"{name}: not UTF-8 text (byte {exc.start} is {raw[exc.start]:#04x})") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise ResultError(f"{name}: not valid JSON ({exc.msg} at line {exc.lineno} column {exc.colno})") from None
    except RecursionError:
        raise ResultError(f"{name}: not a result file (JSON nested too deeply)") from None
    except ValueError as exc:  # e.g. an integer of more than 4300 digits
        raise ResultError(f"{name}: not valid JSON ({str(exc).split(':')[0]})") from None


def read_result_file(path: str | Path) -> Any:
    """A result file's parsed JSON, read bounded. Raises ResultError when it cannot be read."""
    path = Path(path)
    try:
        if not stat.S_ISREG(os.stat(path).st_mode):  # a FIFO would block, a device never end
            raise ResultError(f"cannot read result {str(path)!r}: not a regular file")
        with path.open("rb") as f:
            raw = f.read(MAX_RESULT_BYTES + 1)  # bounded: a huge file or an endless device is not read whole
    except OSError as exc:
        raise ResultError(f"cannot read result {str(path)!r}: {exc.strerror or exc}") from None
    return decode_result(raw, path.name)


def load_result(path: str | Path, scene: Scene | None = None, read_scene: bool = True) -> RunResult:
    """Read and validate a result file (see :func:`parse_result`; ``scene``: for an older file
    without its scene). Raises ResultError for an unreadable or malformed file."""
    path = Path(path)
    return parse_result(read_result_file(path), path.stem, path.parent, scene, read_scene)


# -- replay -----------------------------------------------------------------------------------
class ResultReplay:
    """A result's steps as strip states, one step at a time (for the app's replay).

    A result file holds each step's configurations and obstacle poses, not its protective hulls:
    :meth:`state` certifies the step's configurations in the step's world with the library's
    :class:`~estrip_core.certificate.Certifier` (no insertion: the strip is shown as it was) to
    get its bubbles, connectedness and joint frames. Status, validity, min clearance and update
    time are the file's. Not thread-safe: one thread calls :meth:`state`.

    Args:
        result: a result with its scene.
        robot: the scene's robot, loaded (None: loaded here).

    Raises:
        ResultError: the result carries no scene.
    """

    def __init__(self, result: RunResult, robot: Robot | None = None):
        if result.scene is None:
            raise ResultError(
                f"{result.name}: carries no scene (written before result files held their scene): "
                "give the scene it was run from beside it (--scene FILE)"
            )
        self.result = result
        self.scene: Scene = result.scene
        self.robot = robot if robot is not None else load_robot(self.scene.robot)
        self._params = self.scene.params.replace(insert_rounds=0)
        self._certifier = Certifier(self.robot)

    def __len__(self) -> int:
        return len(self.result.steps)

    def obstacles(self, k: int) -> tuple[Obstacle, ...]:
        """The scene's obstacles at their poses in step ``k`` (without their scripted motion)."""
        poses = self.result.steps[k].poses
        return tuple(replace(o.moved(*poses[o.name]), motion=None) for o in self.scene.obstacles)

    def state(self, k: int) -> StripState:
        """Step ``k`` as a strip state, its hulls certified in its world (about a millisecond)."""
        step = self.result.steps[k]
        Q = np.array(step.configurations)
        u = np.linspace(0.0, 1.0, len(Q))
        cert = self._certifier.certify(Q, u, ObstacleSet.from_obstacles(self.obstacles(k)), self._params)
        b = cert.hulls.bubbles()
        return StripState(
            configurations=_frozen(Q),
            path_parameter=_frozen(u),
            connected=_frozen(np.array(cert.connected, dtype=bool)),
            valid=step.valid,
            status=step.status,
            min_clearance=step.min_clearance,
            joint_positions=_frozen(np.array(cert.kin.joint_pos[:, 1:])),
            spine_a=_frozen(np.array(cert.A)),
            spine_b=_frozen(np.array(cert.B)),
            bubbles=type(b)(*(_frozen(np.array(x)) for x in (b.centre, b.radius, b.config, b.spine))),
            insertions=0,
            removals=0,
            held=False,
            update_ms=step.update_ms,
            task_error=step.task_error,
            robot_q=_frozen(np.array(step.robot_q)),
        )
