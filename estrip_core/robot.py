"""Robots: Pinocchio models from example-robot-data or from a user's URDF/SRDF files.

``load_robot(robot)`` is the one entry point (DESIGN.md). ``robot`` is a name (an
example-robot-data arm, or a mobile manipulator) or a :class:`RobotSpec` (or its mapping form
``{urdf, srdf, package_dirs, tool, mobile, locked_joints}``, a scene file's ``robot``). Every
robot is built the same way: Pinocchio reads the URDF's model and collision geometry
(``buildModelFromUrdf``, ``buildGeomFromUrdf``); a mobile robot is a holonomic base (prismatic x,
prismatic y, revolute z) carrying the arm, joined with ``pin.appendModel`` so that the arm's
geometry comes along unchanged; the self-collision pairs are chosen the ecosystem's way
(:mod:`estrip_core.selfpairs`). The visual geometry, which only the app draws, is read when it is
first asked for (:attr:`Robot.visual_model`), so a headless run never loads its meshes.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import tempfile
import warnings
import xml.etree.ElementTree as ET
from collections.abc import Callable, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from .errors import RobotError, shown
from .selfpairs import SelfPairs, choose_pairs
from .spines import Spines, build_spines

#: Fixed-base arms of example-robot-data that have collision geometry and nq == nv
#: (no continuous joints), mapped to their default tool frame. ``ur3`` is left out on
#: purpose: example-robot-data's ``load("ur3")`` returns the UR5.
ARMS: dict[str, str] = {
    "ur5": "tool0",
    "ur5_limited": "tool0",
    "ur5_gripper": "tool0",
    "ur3_gripper": "tool0",
    "ur10": "tool0",
    "ur10_limited": "tool0",
    "panda": "panda_hand_tcp",
    "panda_collision": "panda_hand_tcp",
    "xarm7": "link_eef",
    "z1": "gripperMover",
}

#: Mobile manipulators: name -> the arm on the base.
MOBILE: dict[str, str] = {"mobile_ur5": "ur5", "mobile_panda": "panda"}

#: Arms whose example-robot-data loader edits the model after reading the URDF (panda_collision
#: turns cylinders into capsules): loaded through the loader itself, visual geometry included.
_LOADER_ONLY = {"panda_collision"}

DEFAULT_ROBOT = "mobile_ur5"

#: Comfortable arm postures (elbow up, tool forward) where example-robot-data's q0 is a
#: stretched-out singular pose; other arms use their SRDF's reference posture.
_POSTURES: dict[str, list[float]] = {name: [0.0, -1.2, 1.5, -0.3, 1.57, 0.0] for name in ARMS if name.startswith("ur")}

# Holonomic base dimensions, the analogue of the Stanford Mobile Platform.
BASE_SIZE = (0.6, 0.5, 0.3)  # platform box, full extents [m]
BASE_MASS = 40.0  # [kg]
BASE_XY_LIMIT = 10.0  # [m], |x|, |y| of the base
BASE_YAW_LIMIT = 2.0 * np.pi  # [rad]
BASE_JOINT_NAMES = ("base_x", "base_y", "base_theta")
BASE_FRAME_NAMES = ("mobile_base", "mobile_base_mount")

#: A URDF or SRDF file larger than this is refused unread [bytes] (as scene files).
MAX_DESCRIPTION_BYTES = 16 * 1024 * 1024

#: The keys of a robot mapping (DESIGN.md "Extensions").
SPEC_KEYS = ("urdf", "srdf", "package_dirs", "tool", "mobile", "locked_joints")


def robot_names() -> list[str]:
    """All names ``load_robot`` accepts, the default first."""
    return [*MOBILE, *ARMS]


@dataclass(frozen=True)
class RobotSpec:
    """A robot described by files: a scene's ``robot`` mapping, with its paths resolved.

    Attributes:
        urdf: the URDF file (absolute path).
        srdf: the SRDF file (absolute path), or None: then the self-collision pairs are all but
            the adjacent bodies' (:mod:`estrip_core.selfpairs`).
        package_dirs: directories that ``package://NAME/...`` mesh URIs resolve in (absolute),
            searched before the URDF's own ancestors and example-robot-data's.
        tool: the default task frame; None: the model's last frame.
        mobile: put the arm on the holonomic base (as ``mobile_ur5``).
        locked_joints: joints held at their planned values (validated against the model).
    """

    urdf: str
    srdf: str | None = None
    package_dirs: tuple[str, ...] = ()
    tool: str | None = None
    mobile: bool = False
    locked_joints: tuple[str, ...] = ()

    @staticmethod
    def from_mapping(data: Mapping[str, Any], base_dir: str | Path | None = None) -> RobotSpec:
        """Validate a ``robot`` mapping; relative paths are relative to ``base_dir`` (a scene
        file's directory; None: the working directory). ``package://`` URIs for ``urdf`` and
        ``srdf`` resolve in ``package_dirs`` and example-robot-data's share directory.

        Raises:
            RobotError: naming the offending key.
        """
        if not isinstance(data, Mapping):
            raise RobotError(f"robot must be a name or a mapping, got {type(data).__name__}")
        extra = sorted(set(data) - set(SPEC_KEYS))
        if extra:
            raise RobotError(f"unknown key in robot: {shown(extra[0])} (allowed: {', '.join(SPEC_KEYS)})")
        if "urdf" not in data:
            raise RobotError("robot lacks 'urdf'")
        base = Path(base_dir) if base_dir is not None else Path.cwd()
        raw_dirs = data.get("package_dirs", [])
        if not isinstance(raw_dirs, list) or not all(isinstance(d, str) and d for d in raw_dirs):
            raise RobotError("robot.package_dirs must be a list of directory names")
        for d in raw_dirs:
            if not os.path.isdir(base / d):
                raise RobotError(f"robot.package_dirs: {shown(str(base / d))} is not a directory")
        dirs = tuple(str((base / d).resolve()) for d in raw_dirs)

        def path(key: str) -> str:
            v = data.get(key)
            if not isinstance(v, str) or not v:
                raise RobotError(f"robot.{key} must be a file name, got {shown(v)}")
            return _resolve(v, base, dirs, f"robot.{key}")

        tool = data.get("tool")
        if tool is not None and (not isinstance(tool, str) or not tool):
            raise RobotError(f"robot.tool must be a frame name, got {shown(tool)}")
        mobile = data.get("mobile", False)
        if not isinstance(mobile, bool):
            raise RobotError(f"robot.mobile must be true or false, got {shown(mobile)}")
        locked = data.get("locked_joints", [])
        if not isinstance(locked, list) or not all(isinstance(j, str) for j in locked):
            raise RobotError("robot.locked_joints must be a list of joint names")
        srdf = None if data.get("srdf") is None else path("srdf")
        return RobotSpec(path("urdf"), srdf, dirs, tool, mobile, tuple(dict.fromkeys(locked)))

    @property
    def label(self) -> str:
        """A short name: the URDF's stem, ``mobile_`` first for a mobile robot."""
        return ("mobile_" if self.mobile else "") + Path(self.urdf).stem

    def to_dict(self) -> dict[str, Any]:
        """The mapping form (absolute paths; round-trips through :meth:`from_mapping`)."""
        out: dict[str, Any] = {"urdf": self.urdf}
        if self.srdf is not None:
            out["srdf"] = self.srdf
        if self.package_dirs:
            out["package_dirs"] = list(self.package_dirs)
        if self.tool is not None:
            out["tool"] = self.tool
        out["mobile"] = self.mobile
        if self.locked_joints:
            out["locked_joints"] = list(self.locked_joints)
        return out

    def __str__(self) -> str:
        return self.label


@dataclass(frozen=True)
class Robot:
    """A robot ready for the elastic strip.

    Attributes:
        name: the name it was loaded by (a file robot: :attr:`RobotSpec.label`).
        model: kinematic and inertial model (nq == nv).
        collision_model: the robot's real collision geometry; collision-freeness is promised for
            it. Its collision pairs are the self-collision pairs checked (:attr:`self_pairs`).
        visual: the visual geometry, or a function that reads it (see :attr:`visual_model`).
        spines: one enclosing capsule per collision geometry (§2.2).
        tool_frame: name of the default task frame (the arm's tool).
        q_nominal: a comfortable configuration inside the limits, shape (nq,).
        self_pairs: how the self-collision pairs were chosen.
        spec: the files it was built from (None for a named robot).
    """

    name: str
    model: pin.Model
    collision_model: pin.GeometryModel
    visual: pin.GeometryModel | Callable[[], pin.GeometryModel] = field(repr=False)
    spines: Spines
    tool_frame: str
    q_nominal: np.ndarray = field(repr=False)
    self_pairs: SelfPairs | None = None
    spec: RobotSpec | None = None

    @cached_property
    def visual_model(self) -> pin.GeometryModel:
        """The visual geometry, for display only: read on first use (meshes can be large: the
        Panda's are 134k triangles), then kept.

        Raises:
            RobotError: when its meshes cannot be read.
        """
        return self.visual() if callable(self.visual) else self.visual

    @property
    def nq(self) -> int:
        return self.model.nq

    @property
    def joint_names(self) -> list[str]:
        """Names of the actuated joints, in q order (the universe joint excluded)."""
        return [self.model.names[j] for j in range(1, self.model.njoints)]

    @property
    def lower(self) -> np.ndarray:
        """Lower joint limits [m or rad], shape (nq,)."""
        return np.asarray(self.model.lowerPositionLimit, dtype=float).copy()

    @property
    def upper(self) -> np.ndarray:
        """Upper joint limits [m or rad], shape (nq,)."""
        return np.asarray(self.model.upperPositionLimit, dtype=float).copy()

    @property
    def mobile(self) -> bool:
        """True when the robot stands on the holonomic base (its first joints are the base's)."""
        return tuple(self.joint_names[: len(BASE_JOINT_NAMES)]) == BASE_JOINT_NAMES


def default_plan(robot: Robot, drive: float = 3.0, sweep: float = 1.0) -> np.ndarray:
    """A plan for a robot that has no scene, shape (2, nq): a mobile base drives ``drive`` [m]
    along x with the arm at its nominal posture; a fixed arm sweeps its first joint through
    ``2 sweep`` [rad] around it (inside its limits)."""
    q0 = robot.q_nominal.copy()
    q1 = q0.copy()
    if robot.mobile:
        q1[0] += drive
    else:
        q0[0] = max(robot.lower[0] + 0.05, q0[0] - sweep)
        q1[0] = min(robot.upper[0] - 0.05, q1[0] + sweep)
    return np.stack([q0, q1])


# -- files -----------------------------------------------------------------------------------------
def erd_share_dir() -> Path | None:
    """example-robot-data's share directory (``package://example-robot-data/...`` resolves in it)."""
    try:
        from example_robot_data.robots_loader import getModelPath
    except ImportError:  # pragma: no cover - an install problem, not user input
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            robots = Path(getModelPath("ur_description/urdf/ur5_robot.urdf"))
        except OSError:  # pragma: no cover
            return None
    return robots.resolve().parent.parent  # <share>/example-robot-data/robots -> <share>


def _package_search(dirs: tuple[str, ...]) -> list[Path]:
    share = erd_share_dir()
    return [Path(d) for d in dirs] + ([share] if share is not None else [])


def _is_file(p: Path) -> bool:
    """``p.is_file()``, False for a name the system cannot even look up (too long, bad bytes)."""
    try:
        return p.is_file()
    except (OSError, ValueError):
        return False


def _resolve(ref: str, base: Path, dirs: tuple[str, ...], what: str) -> str:
    """An existing file's absolute path from a path (relative to ``base``), a ``file://`` URI or a
    ``package://NAME/REST`` URI (``NAME/REST`` under one of ``dirs`` or example-robot-data's)."""
    if ref.startswith("package://"):
        rest = ref[len("package://") :]
        for d in _package_search(dirs):
            cand = d / rest
            if _is_file(cand):
                return str(cand.resolve())
        raise RobotError(f"{what}: {shown(ref)} is in no package directory (give robot.package_dirs)")
    if ref.startswith("file://"):
        ref = ref[len("file://") :]
    p = base / ref
    if not _is_file(p):
        raise RobotError(f"{what}: no file {shown(str(p))}")
    return str(p.resolve())


def _read_xml(path: str, what: str) -> tuple[str, ET.Element]:
    """The text and root of an XML file, read in memory with a size cap."""
    name = Path(path).name
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_DESCRIPTION_BYTES + 1)
    except OSError as exc:
        raise RobotError(f"cannot read {what} {path!r}: {exc.strerror or exc}") from None
    if len(raw) > MAX_DESCRIPTION_BYTES:
        raise RobotError(f"{what} {name}: larger than {MAX_DESCRIPTION_BYTES // 2**20} MiB")
    try:
        text = raw.decode("utf-8")
        root = ET.fromstring(text)
    except UnicodeDecodeError as exc:
        raise RobotError(f"{what} {name}: not UTF-8 text (byte {exc.start})") from None
    except ET.ParseError as exc:
        raise RobotError(f"{what} {name}: malformed XML ({exc})") from None
    return text, root


@contextmanager
def _quiet_stderr():
    """Collect what C++ code (urdfdom, assimp) writes to file descriptor 2 meanwhile; yields a
    list that holds the text afterwards. Keeps a bad file to the one error line we raise."""
    out: list[str] = []
    try:
        saved = os.dup(2)
    except OSError:  # no stderr to redirect
        yield out
        return
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield out
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            out.append(tmp.read(65536).decode("utf-8", "replace"))


def _first_error(captured: list[str]) -> str:
    for line in "".join(captured).splitlines():
        line = line.strip()
        if line.startswith("Error:"):
            return line[len("Error:") :].strip()
    return ""


def _from_urdf(path: str, package_dirs: list[str], what: str) -> tuple[pin.Model, pin.GeometryModel]:
    """Model and collision geometry of a URDF file; one clear RobotError for a bad one."""
    _, root = _read_xml(path, "URDF")
    name = Path(path).name
    if root.tag != "robot":
        raise RobotError(f"URDF {name}: the root element is <{root.tag}>, not <robot>")
    with _quiet_stderr() as captured:
        try:
            model = pin.buildModelFromUrdf(path)
        except (ValueError, RuntimeError) as exc:
            model, error = None, str(exc)
    if model is None:
        detail = _first_error(captured) or error.strip().splitlines()[0]
        raise RobotError(f"URDF {name}: {detail}")
    _check_joints(model, f"{what} ({name})")
    with _quiet_stderr() as captured:
        try:
            collision = pin.buildGeomFromUrdf(model, path, pin.GeometryType.COLLISION, package_dirs=package_dirs)
        except (ValueError, RuntimeError) as exc:
            collision, error = None, str(exc)
    if collision is None:
        detail = _first_error(captured) or error.strip().splitlines()[0]
        raise RobotError(f"URDF {name}: collision geometry: {detail}")
    if collision.ngeoms == 0:
        raise RobotError(f"URDF {name}: no collision geometry (the strip needs <collision> elements)")
    _check_visual_files(root, Path(path).parent, package_dirs, name)
    return model, collision


def _check_visual_files(root: ET.Element, urdf_dir: Path, package_dirs: list[str], name: str) -> None:
    """Every visual mesh file exists (they are read later, when the robot is first drawn)."""
    for mesh in root.iter("mesh"):
        ref = mesh.get("filename", "")
        if not ref:
            raise RobotError(f"URDF {name}: a <mesh> has no filename")
        if ref.startswith("package://"):
            rest = ref[len("package://") :]
            if not any(_is_file(Path(d) / rest) for d in package_dirs):
                raise RobotError(f"URDF {name}: mesh {ref!r} is in no package directory")
        else:
            p = Path(ref[len("file://") :] if ref.startswith("file://") else ref)
            if not _is_file(p if p.is_absolute() else urdf_dir / p):
                raise RobotError(f"URDF {name}: mesh file {ref!r} not found")


def _visual_from_urdf(model: pin.Model, path: str, package_dirs: list[str]) -> pin.GeometryModel:
    with _quiet_stderr() as captured:
        try:
            return pin.buildGeomFromUrdf(model, path, pin.GeometryType.VISUAL, package_dirs=package_dirs)
        except (ValueError, RuntimeError) as exc:
            error = str(exc)
    raise RobotError(f"URDF {Path(path).name}: visual geometry: {_first_error(captured) or error}")


def _check_joints(model: pin.Model, what: str) -> None:
    """Only 1-DOF revolute and prismatic joints with finite limits (what the strip supports)."""
    for j in range(1, model.njoints):
        joint, name = model.joints[j], model.names[j]
        sn = joint.shortname()
        if joint.nq != joint.nv or sn.startswith("JointModelRUB"):
            raise RobotError(
                f"robot {what}: joint {name!r} is continuous (nq != nv), which the strip does not support;"
                " give it limits (type revolute) in the URDF"
            )
        if joint.nv != 1 or not (sn.startswith("JointModelR") or sn.startswith("JointModelP")):
            raise RobotError(f"robot {what}: joint {name!r} ({sn}) is not a 1-DOF revolute or prismatic joint")
        lo, hi = model.lowerPositionLimit[joint.idx_q], model.upperPositionLimit[joint.idx_q]
        if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
            raise RobotError(f"robot {what}: joint {name!r} has no finite limits (lower {lo}, upper {hi})")


def _srdf_text(path: str, model: pin.Model, what: str) -> str:
    """The SRDF's text, after checking that every link its disabled pairs name is in the model."""
    text, root = _read_xml(path, "SRDF")
    name = Path(path).name
    if root.tag != "robot":
        raise RobotError(f"SRDF {name}: the root element is <{root.tag}>, not <robot>")
    for d in root.iter("disable_collisions"):
        for key in ("link1", "link2"):
            link = d.get(key)
            if link is None:
                raise RobotError(f"SRDF {name}: a <disable_collisions> lacks {key}")
            if not model.existFrame(link):
                raise RobotError(f"SRDF {name}: <disable_collisions> names link {link!r}, which {what} does not have")
    return text


def _reference_posture(model: pin.Model, srdf: str | None, wanted: str | None) -> np.ndarray:
    """The SRDF's posture ``wanted`` (or its first one), else the neutral configuration, clipped
    into the limits, shape (nq,)."""
    q = pin.neutral(model)
    if srdf is not None:
        root = ET.fromstring(srdf)
        names = [g.get("name") for g in root.iter("group_state") if g.get("name")]
        if names:
            with _quiet_stderr():
                pin.loadReferenceConfigurationsFromXML(model, srdf, False)
            refs = model.referenceConfigurations
            for n in ([wanted] if wanted else []) + names:
                if n in refs:
                    q = np.asarray(refs[n], dtype=float)
                    break
    return np.clip(q, model.lowerPositionLimit, model.upperPositionLimit)


# -- the mobile base --------------------------------------------------------------------------------
def _base_model() -> tuple[pin.Model, pin.GeometryModel, int]:
    """PX, PY, RZ joints with a box platform; returns (model, geometry, mount frame id)."""
    model = pin.Model()
    tiny = pin.Inertia(1e-3, np.zeros(3), 1e-6 * np.eye(3))  # keeps crba regular
    jx = model.addJoint(0, pin.JointModelPX(), pin.SE3.Identity(), BASE_JOINT_NAMES[0])
    model.appendBodyToJoint(jx, tiny, pin.SE3.Identity())
    jy = model.addJoint(jx, pin.JointModelPY(), pin.SE3.Identity(), BASE_JOINT_NAMES[1])
    model.appendBodyToJoint(jy, tiny, pin.SE3.Identity())
    jz = model.addJoint(jy, pin.JointModelRZ(), pin.SE3.Identity(), BASE_JOINT_NAMES[2])
    sx, sy, sz = BASE_SIZE
    box_inertia = pin.Inertia.FromBox(BASE_MASS, sx, sy, sz)
    centre = pin.SE3(np.eye(3), np.array([0.0, 0.0, sz / 2]))
    model.appendBodyToJoint(jz, box_inertia.se3Action(centre), pin.SE3.Identity())
    lim = np.array([BASE_XY_LIMIT, BASE_XY_LIMIT, BASE_YAW_LIMIT])
    model.lowerPositionLimit = -lim
    model.upperPositionLimit = lim
    model.addFrame(pin.Frame(BASE_FRAME_NAMES[0], jz, 0, pin.SE3.Identity(), pin.FrameType.BODY))
    mount = model.addFrame(
        pin.Frame(BASE_FRAME_NAMES[1], jz, 0, pin.SE3(np.eye(3), np.array([0.0, 0.0, sz])), pin.FrameType.OP_FRAME)
    )
    geom = pin.GeometryModel()
    import coal

    geom.addGeometryObject(pin.GeometryObject("mobile_base_box", jz, centre, coal.Box(sx, sy, sz)))
    return model, geom, mount


def _visual_base() -> pin.GeometryModel:
    import coal

    sx, sy, sz = BASE_SIZE
    geom = pin.GeometryModel()
    obj = pin.GeometryObject(
        "mobile_base_box_visual", 3, pin.SE3(np.eye(3), np.array([0, 0, sz / 2])), coal.Box(sx, sy, sz)
    )
    obj.meshColor = np.array([0.35, 0.38, 0.42, 1.0])
    geom.addGeometryObject(obj)
    return geom


def _on_base(model: pin.Model, collision: pin.GeometryModel, what: str) -> tuple[pin.Model, pin.GeometryModel, int]:
    """The arm on the holonomic base; returns (model, collision geometry, number of base geometries)."""
    clash = sorted(set(BASE_JOINT_NAMES + BASE_FRAME_NAMES) & {f.name for f in model.frames})
    if clash:
        raise RobotError(f"robot {what}: its frame {clash[0]!r} clashes with the mobile base's")
    base, base_geom, mount = _base_model()
    joined, joined_geom = pin.appendModel(base, model, base_geom, collision, mount, pin.SE3.Identity())
    return joined, joined_geom, base_geom.ngeoms


def _visual_on_base(model: pin.Model, visual: pin.GeometryModel) -> pin.GeometryModel:
    base, _, mount = _base_model()
    return pin.appendModel(base, model, _visual_base(), visual, mount, pin.SE3.Identity())[1]


# -- assembly ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Arm:
    """What the assembly needs of an arm, however it was read."""

    label: str
    model: pin.Model
    collision: pin.GeometryModel
    visual: Callable[[], pin.GeometryModel]
    srdf: str | None
    q_nominal: np.ndarray
    tool: str


def _assemble(arm: _Arm, mobile: bool, spec: RobotSpec | None, locked: tuple[str, ...] = ()) -> Robot:
    what = arm.label
    if not arm.model.existFrame(arm.tool):
        frames = [f.name for f in arm.model.frames][-6:]
        raise RobotError(f"robot {what} has no tool frame {arm.tool!r} (its last frames: {', '.join(frames)})")
    if mobile:
        model, collision, n_base = _on_base(arm.model, arm.collision, what)
        arm_model, arm_visual = arm.model, arm.visual
        visual: Callable[[], pin.GeometryModel] = lambda: _visual_on_base(arm_model, arm_visual())  # noqa: E731
        q_nominal = np.concatenate([np.zeros(3), arm.q_nominal])
    else:
        model, collision, n_base, visual, q_nominal = arm.model, arm.collision.copy(), 0, arm.visual, arm.q_nominal
    joints = list(model.names)[1:]
    unknown = [j for j in locked if j not in joints]
    if unknown:
        names = ", ".join(joints)
        raise RobotError(f"robot.locked_joints: robot {what} has no joint {unknown[0]!r} (its joints: {names})")
    pairs = choose_pairs(model, collision, q_nominal, arm.srdf, frozenset(range(n_base)))
    return Robot(
        name=what,
        model=model,
        collision_model=collision,
        visual=visual,
        spines=build_spines(collision),
        tool_frame=arm.tool,
        q_nominal=q_nominal,
        self_pairs=pairs,
        spec=spec,
    )


def _erd_arm(name: str) -> _Arm:
    """An example-robot-data arm from its loader's files (its URDF, its SRDF if any)."""
    try:
        from example_robot_data.robots_loader import ROBOTS, getModelPath
    except ImportError as exc:  # pragma: no cover - an install problem, not user input
        raise RobotError("example-robot-data-loaders is not installed") from exc
    loader = ROBOTS[name]
    rel = os.path.join(loader.path, loader.urdf_subpath, loader.urdf_filename)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        robots_dir = getModelPath(rel)
    package_dirs = [str(Path(robots_dir).resolve().parent.parent)]
    urdf = os.path.join(robots_dir, rel)
    srdf_path = (
        os.path.join(robots_dir, loader.path, loader.srdf_subpath, loader.srdf_filename)
        if loader.srdf_filename
        else None
    )
    if name in _LOADER_ONLY:
        with warnings.catch_warnings(), _quiet_stderr():
            warnings.simplefilter("ignore")
            wrapper = loader().robot
        model, collision = wrapper.model, wrapper.collision_model
        loaded_visual = wrapper.visual_model
        visual: Callable[[], pin.GeometryModel] = lambda: loaded_visual  # noqa: E731
    else:
        model, collision = _from_urdf(urdf, package_dirs, name)
        visual = functools.partial(_visual_from_urdf, model, urdf, package_dirs)
    srdf = _srdf_text(srdf_path, model, name) if srdf_path else None
    if name in _POSTURES:
        q = np.clip(np.asarray(_POSTURES[name], float), model.lowerPositionLimit, model.upperPositionLimit)
    else:
        q = _reference_posture(model, srdf, loader.ref_posture)
    return _Arm(name, model, collision, visual, srdf, q, ARMS[name])


def _file_arm(spec: RobotSpec) -> _Arm:
    package_dirs = [*spec.package_dirs]
    for parent in list(Path(spec.urdf).parents)[:4]:  # package://NAME/... next to the URDF's package
        package_dirs.append(str(parent))
    share = erd_share_dir()
    if share is not None:
        package_dirs.append(str(share))
    label = spec.label
    model, collision = _from_urdf(spec.urdf, package_dirs, label)
    srdf = _srdf_text(spec.srdf, model, label) if spec.srdf else None
    tool = spec.tool if spec.tool is not None else model.frames[model.nframes - 1].name
    visual = functools.partial(_visual_from_urdf, model, spec.urdf, package_dirs)
    return _Arm(label, model, collision, visual, srdf, _reference_posture(model, srdf, None), tool)


def _build(key: str | RobotSpec) -> Robot:
    if isinstance(key, RobotSpec):
        return _assemble(_file_arm(key), key.mobile, key, key.locked_joints)
    if key in ARMS:
        return _assemble(_erd_arm(key), False, None)
    if key in MOBILE:
        return dataclasses.replace(_assemble(_erd_arm(MOBILE[key]), True, None), name=key)
    raise RobotError(f"unknown robot {shown(key)}; valid names: {', '.join(robot_names())}")


@functools.lru_cache(maxsize=16)
def _cached(key: str | RobotSpec, _stamps: tuple = ()) -> Robot:
    return _build(key)


def _stamps(spec: RobotSpec) -> tuple:
    """Modification times and sizes of a spec's files: an edited file is read again."""
    out = []
    for p in (spec.urdf, spec.srdf):
        if p is not None:
            try:
                st = os.stat(p)
            except OSError as exc:
                raise RobotError(f"cannot read {p!r}: {exc.strerror or exc}") from None
            out.append((st.st_mtime_ns, st.st_size))
    return tuple(out)


def load_robot(robot: str | RobotSpec | Mapping[str, Any] = DEFAULT_ROBOT) -> Robot:
    """Load a robot: a name (see :func:`robot_names`), a :class:`RobotSpec`, or its mapping form
    (a scene file's ``robot``; relative paths in it are relative to the working directory).

    The model is built once per process and shared: treat ``model`` and the geometry models
    as read-only (create your own ``Data`` objects).

    Raises:
        RobotError: for an unknown name (listing the valid ones) or a bad file, in one line.
    """
    if isinstance(robot, Mapping):
        robot = RobotSpec.from_mapping(robot)
    if isinstance(robot, RobotSpec):
        return _cached(robot, _stamps(robot))
    if not isinstance(robot, str):
        raise RobotError(f"robot must be a name or a mapping, got {type(robot).__name__}")
    return _cached(robot)
