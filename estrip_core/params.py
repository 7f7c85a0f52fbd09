"""Strip parameters: one frozen, validated object that the loop swaps whole."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields

from .errors import ParameterError

#: Longest planner slice a strip update may be asked to wait for [s]: every update (the app's
#: loop, a headless run) waits for its slice, so it stays a fraction of a second. (A slice ends
#: after the tree extension under way: one more extension, measured 20-70 ms, may follow.)
MAX_REPLAN_SLICE = 0.1

#: Longest replanning attempt before it gives up [s] (planning time; the search trees grow
#: meanwhile, and the robot holds). Five minutes: ten times the default.
MAX_REPLAN_BUDGET = 300.0

#: The time-like fields and their upper bounds [s].
TIME_LIMITS = {"replan_slice": MAX_REPLAN_SLICE, "replan_budget": MAX_REPLAN_BUDGET}


@dataclass(frozen=True)
class StripParams:
    """Gains and limits of the elastic strip. Every field is checked at construction.

    Units: forces in N, distances in m, joint values in rad or m.
    """

    k_c: float = 1.0
    """Contraction gain of the internal force [N/m] (§2.5)."""
    k_r: float = 1.0
    """Repulsion gain of the external force [N/m] (§2.5)."""
    d0: float = 0.3
    """Region of influence of obstacles [m] (§2.5)."""
    d0_self: float = 0.15
    """Region of influence of the link-link repulsion between the robot's own bodies [m]
    (only once a pair comes closer than it is anywhere on the plan). Its force at contact,
    ``k_r d0_self``, is what holds a body off the robot's own links against an obstacle's
    repulsion (up to ``k_r d0``): at 0.05 m the obstacles folded a Panda's hand onto its base
    link, a millimetre away, and the certificate of such a strip needs a configuration every
    few millimetres (issue 13's clutter family: 84 and 91 configurations on two layouts,
    38 and 26 at 0.15 m; 0.25 m no better)."""
    k_limit: float = 1.0
    """Gain of the joint-limit potential [N m/rad or N/m]."""
    limit_margin: float = 0.1
    """Distance to a joint limit at which the joint-limit potential starts [rad or m]."""
    step: float = 10.0
    """Gain from joint acceleration A^-1 Gamma to joint displacement per update [s^2]."""
    max_step: float = 0.02
    """Largest displacement of any joint in one update [rad or m]."""
    min_configs: int = 2
    """Redundant configurations are removed only while the strip has more than this many."""
    max_configs: int = 128
    """Configurations are inserted only while the strip has fewer than this many."""
    insert_rounds: int = 3
    """Rounds of midpoint insertion per update to reconnect hulls (§2.6)."""
    removal_delay: int = 25
    """Updates an inserted configuration is kept at least, against insert/remove flicker."""
    removal_margin: float = 0.01
    """Extra clearance [m] a removal must leave, so insertion and removal do not alternate."""
    k_posture: float = 0.05
    """Gain of the posture potential toward the desired posture (§2.7), inertia-weighted
    (a joint acceleration per unit posture error) [1/s^2]; in the task modes it acts in the
    null space, in free mode directly. 0 switches it off."""
    k_tension: float = 2.0
    """Gain of the joint-space tension toward each configuration's chord point (free mode; a
    potential like the posture's) [1/s^2]. The contraction of §2.5 acts on control points
    (joint origins): motions those do not see (a wrist's turn, an arm's self-motion) are held
    only by the weak posture, and in clutter the repulsions drift them, lengthening a detour in
    joint space without gaining clearance. 0 switches it off (the paper's strip)."""
    k_task: float = 1.0
    """Fraction of the task-frame error the task servo closes per update, in [0, 1] (§3)."""
    task_suspend: float = 0.12
    """The task is suspended at a configuration when the bodies rigidly attached to the task
    frame come closer than this to an obstacle at their planned pose [m]."""
    task_resume: float = 0.17
    """... and resumed once that planned clearance exceeds this (hysteresis, >= task_suspend) [m]."""
    task_yield: float = 0.005
    """... and likewise when a configuration's own clearance falls below this although its task
    holds: the null-space motion cannot keep it clear [m]."""
    task_ramp: float = 0.05
    """Increase of the task servo's weight per update on resumption, in (0, 1] (smooth)."""
    task_tolerance: float = 0.001
    """Task-frame position error [m] above which the task is reported suspended (blocked)."""
    task_tolerance_rot: float = 0.01
    """Task-frame orientation error [rad] (base mode: heading) above which the task is reported
    suspended (blocked)."""
    replan_after: int = 2
    """Consecutive uncertified updates before the planner is started; 0 disables it."""
    replan_budget: float = 30.0
    """Planner time [s] before a replanning attempt gives up (at most ``MAX_REPLAN_BUDGET``)."""
    replan_slice: float = 0.004
    """Planner time per strip update [s]: planning runs in slices, the updates go on (at most
    ``MAX_REPLAN_SLICE``: the update waits for it)."""
    replan_margin: float = 0.04
    """Extra clearance [m] every motion the planner adds keeps (less next to an obstacle already
    closer than twice this, and halved each time the search runs long without a path)."""
    route_share: float = 0.05
    """Fraction of the strip's update time spent on alternative routes (candidate checks and
    background searches), in [0, 1); 0 switches them off."""
    route_hysteresis: float = 0.1
    """A candidate route replaces the strip only when it is shorter by this fraction (the
    scene's plan: unless it is longer by this fraction, once clear of every obstacle) ..."""
    route_gain: float = 0.05
    """... and by at least this much joint-space length [m and rad together]."""
    explore_ratio: float = 1.5
    """The planner searches an alternative route in the background while the certified strip is
    longer than this many times the straight motion to its goal (0: never)."""

    def __post_init__(self) -> None:
        positive = {"d0", "d0_self", "step", "max_step", "task_ramp", "replan_budget", "replan_slice"}
        for f in fields(self):
            v = getattr(self, f.name)
            if f.type == "int" or f.type is int:
                if isinstance(v, bool) or not isinstance(v, int):
                    raise ParameterError(f"{f.name} must be an integer, got {v!r}")
                low = 2 if f.name.endswith("configs") else 0
                if v < low:
                    raise ParameterError(f"{f.name} must be >= {low}, got {v}")
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ParameterError(f"{f.name} must be a finite number, got {v!r}")
            if v < 0 or (f.name in positive and v == 0):
                raise ParameterError(f"{f.name} must be {'> 0' if f.name in positive else '>= 0'}, got {v}")
            object.__setattr__(self, f.name, float(v))
        for name, limit in TIME_LIMITS.items():
            if getattr(self, name) > limit:
                raise ParameterError(f"{name} must be at most {limit:g} s, got {getattr(self, name):g}")
        for name in ("k_task", "task_ramp", "route_hysteresis"):
            if getattr(self, name) > 1.0:
                raise ParameterError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if self.route_share >= 1.0:
            raise ParameterError(f"route_share must be in [0, 1), got {self.route_share}")
        for name in ("task_suspend", "task_yield"):
            if self.task_resume < getattr(self, name):
                raise ParameterError(f"task_resume ({self.task_resume}) must be >= {name} ({getattr(self, name)})")
        if self.min_configs > self.max_configs:
            raise ParameterError(f"min_configs ({self.min_configs}) must not exceed max_configs ({self.max_configs})")

    def replace(self, **changes) -> StripParams:
        """A validated copy with ``changes`` (unknown names raise ParameterError)."""
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            raise ParameterError(f"unknown parameter(s): {', '.join(sorted(unknown))}")
        return dataclasses.replace(self, **changes)

    @staticmethod
    def names() -> list[str]:
        return [f.name for f in fields(StripParams)]

    @staticmethod
    def integer_names() -> set[str]:
        """The fields that take whole numbers (counts)."""
        return {f.name for f in fields(StripParams) if f.type in (int, "int")}
