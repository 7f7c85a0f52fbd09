"""The replanning supervisor and the task suspension, each on its own (no strip is built)."""

import gc
import weakref

import numpy as np

from estrip_core import ObstacleSet, PlannerStatus, StripParams
from estrip_core.status import SearchStatus
from estrip_core.supervisor import COLLIDING_SLICE, REPLAN_BACKOFF, ReplanSupervisor
from estrip_core.task import Suspension

EMPTY = ObstacleSet.from_obstacles([])


class FakeSearch:
    """A search that answers ``outcome`` after ``slices`` slices."""

    def __init__(
        self, outcome: SearchStatus, slices: int = 2, start_failed: bool = False, first_after: int | None = None
    ):
        self.outcome, self.left = outcome, slices
        self.status = SearchStatus.FAILED if start_failed else SearchStatus.PLANNING
        self.path = np.zeros((2, 3)) if outcome == SearchStatus.FOUND else None
        self.first_path: np.ndarray | None = None
        self.first_after = first_after  # slices until a first path to hand over (None: never)
        self.budgets: list[float] = []

    def advance(self, budget: float) -> SearchStatus:
        self.budgets.append(budget)
        if self.status == SearchStatus.PLANNING:
            self.left -= 1
            if self.first_after is not None and len(self.budgets) >= self.first_after:
                self.first_path = np.ones((3, 3))
            if self.left <= 0:
                self.status = self.outcome
        return self.status

    def summary(self) -> dict:
        return {"status": str(self.status)}


def _supervisor(outcome, **kw):
    started: list[FakeSearch] = []

    def start(world, params, seed):
        started.append(FakeSearch(outcome, **kw))
        return started[-1]

    return ReplanSupervisor(start), started


def test_a_search_starts_after_replan_after_uncertified_updates_and_hands_over_its_path():
    sup, started = _supervisor(SearchStatus.FOUND, slices=2)
    p = StripParams(replan_after=3, replan_slice=0.01)
    for _ in range(2):
        sup.watch(False, EMPTY, p)
    assert not started and sup.status == PlannerStatus.IDLE
    sup.watch(False, EMPTY, p)
    assert len(started) == 1 and sup.status == PlannerStatus.PLANNING and sup.running
    assert sup.advance(p) is None  # first slice: still planning
    path = sup.advance(p)
    assert path is not None and sup.status == PlannerStatus.REPLANNED and sup.replans == 1 and not sup.running
    assert started[0].budgets == [0.01, 0.01], "each update gives the search one slice"
    assert sup.advance(p) is None and sup.status == PlannerStatus.IDLE


def test_a_search_gets_longer_slices_while_the_strip_collides():
    """A colliding strip holds and has nothing certified: its search takes at least
    COLLIDING_SLICE per update, a user's longer slice as it is, and the usual slice again once the
    strip is clear of the obstacle (still uncertified) or its first path is handed over."""
    sup, started = _supervisor(SearchStatus.FOUND, slices=10, first_after=4)
    p = StripParams(replan_after=3, replan_slice=0.002)
    sup.watch(False, EMPTY, p, colliding=True)  # a collision starts the search at once
    assert len(started) == 1
    sup.advance(p)
    sup.watch(False, EMPTY, p, colliding=False)
    sup.advance(p)
    sup.watch(False, EMPTY, p, colliding=True)
    sup.advance(p.replace(replan_slice=0.05))
    sup.watch(False, EMPTY, p, colliding=True)
    assert sup.advance(p) is not None  # the fourth slice hands the first path over
    sup.advance(p)  # shortening it
    assert started[0].budgets == [COLLIDING_SLICE, 0.002, 0.05, COLLIDING_SLICE, 0.002]


def test_a_failed_search_backs_off_before_the_next():
    sup, started = _supervisor(SearchStatus.FAILED, slices=1)
    p = StripParams(replan_after=2)
    sup.watch(False, EMPTY, p)
    sup.watch(False, EMPTY, p)
    assert sup.advance(p) is None and sup.status == PlannerStatus.FAILED and sup.failures == 1
    updates = 0
    while len(started) == 1:
        sup.watch(False, EMPTY, p)
        updates += 1
        assert updates < 1000
    assert updates == (REPLAN_BACKOFF + 1) * p.replan_after, "the next search waits the back-off"


def test_recovery_cancels_the_fallback_but_not_a_requested_search():
    sup, started = _supervisor(SearchStatus.FOUND, slices=50)
    p = StripParams(replan_after=1)
    sup.watch(False, EMPTY, p)
    assert sup.running
    sup.watch(True, EMPTY, p)  # certified again: the fallback is not needed
    assert not sup.running and sup.status == PlannerStatus.IDLE
    assert sup.request(EMPTY, p) and not sup.request(EMPTY, p), "one search at a time"
    sup.watch(True, EMPTY, p)
    assert sup.running, "a search the user asked for runs on"


def test_a_search_that_cannot_start_is_reported_failed_at_once():
    sup, started = _supervisor(SearchStatus.FAILED, start_failed=True)
    p = StripParams(replan_after=1)
    sup.watch(False, EMPTY, p)
    assert sup.status == PlannerStatus.FAILED and sup.failures == 1 and not sup.running


def test_the_supervisor_does_not_keep_its_strip_alive(mobile_ur5):
    from estrip_core import ElasticStrip, default_plan

    strip = ElasticStrip(mobile_ur5, default_plan(mobile_ur5), 8)
    alive = weakref.ref(strip)
    gc.disable()
    try:
        del strip
        assert alive() is None, "freed by reference counting alone, without the full collection"
    finally:
        gc.enable()


def test_suspension_hysteresis_and_ramp():
    p = StripParams(task_suspend=0.12, task_resume=0.17, task_ramp=0.25, task_yield=0.005)
    u = np.linspace(0, 1, 5)
    s = Suspension(u)
    far = np.full(5, 1.0)
    np.testing.assert_array_equal(s.update(u, far, None, p), 1.0)
    planned = far.copy()
    planned[2] = 0.1  # an obstacle on the task path at the middle configuration
    w = s.update(u, planned, None, p)
    assert w[2] == 0.0 and s.suspended(u)[2] and not s.suspended(u)[[0, 1, 3, 4]].any()
    planned[2] = 0.15  # between suspend and resume: stays suspended (hysteresis)
    assert s.update(u, planned, None, p)[2] == 0.0
    planned[2] = 0.2  # beyond resume: the weight ramps back by task_ramp per update
    ramp = [s.update(u, planned, None, p)[2] for _ in range(5)]
    np.testing.assert_allclose(ramp, [0.25, 0.5, 0.75, 1.0, 1.0])
    own = far.copy()
    own[1] = 0.001  # a configuration's own clearance below task_yield: it yields
    assert s.update(u, far, own, p)[1] == 0.0
    own[1] = 0.1  # ... until above task_resume
    assert s.update(u, far, own, p)[1] == 0.0
    own[1] = 0.2
    assert s.update(u, far, own, p)[1] > 0.0
    # Read at other parameters (configurations inserted, removed): interpolated.
    assert not s.suspended(np.array([0.1, 0.9])).any()


def test_a_configuration_held_off_by_the_hystereses_only_resumes_when_marked_resumable():
    p = StripParams(task_suspend=0.12, task_resume=0.17, task_ramp=0.5, task_yield=0.005)
    u = np.linspace(0, 1, 4)
    s = Suspension(u)
    far = np.full(4, 1.0)
    own = far.copy()
    own[1] = 0.001  # it yields
    s.update(u, far, own, p)
    planned = far.copy()
    planned[2] = 0.1  # infeasible: its task bodies' planned pose is within task_suspend
    s.update(u, planned, own, p)
    own[1] = 0.1  # clear again, but short of task_resume: held off by the hysteresis only
    planned[2] = 0.14  # in the planned hysteresis band
    held = s.held_off(u, planned, own, p)
    np.testing.assert_array_equal(held, [False, True, True, False])
    assert s.update(u, planned, own, p)[1] == 0.0  # without a mark it waits for task_resume
    w = s.update(u, planned, own, p, resumable=held)
    assert w[1] == 0.5 and w[2] == 0.5 and not s.suspended(u).any()
    # A mark never overrides infeasibility or a clearance below task_yield.
    planned[2], own[1] = 0.1, 0.001
    w = s.update(u, planned, own, p, resumable=np.ones(4, dtype=bool))
    assert w[1] == 0.0 and w[2] == 0.0


def test_a_first_path_is_handed_over_at_once_and_its_shortened_path_offered_later():
    """A search that hands over its first path: the strip follows it at once (status replanned,
    the fallback no longer "running"), recovery does not cancel the shortening, and the shortened
    path comes as an offer, once; blocked again meanwhile, a fresh search starts."""
    p = StripParams(replan_after=1)
    sup, started = _supervisor(SearchStatus.FOUND, slices=4, first_after=2)
    sup.watch(False, EMPTY, p)
    assert sup.advance(p) is None  # slice 1: nothing yet
    first = sup.advance(p)  # slice 2: the first path
    np.testing.assert_array_equal(first, np.ones((3, 3)))
    assert sup.status == PlannerStatus.REPLANNED and sup.replans == 1 and not sup.running and sup.handed
    sup.watch(True, EMPTY, p)  # the strip follows it, certified: the shortening goes on
    assert sup.search is started[0] and sup.take_offer() is None
    assert sup.advance(p) is None  # slice 3: still shortening, the first path is not handed twice
    assert sup.advance(p) is None and sup.search is None  # slice 4: found
    np.testing.assert_array_equal(sup.take_offer(), np.zeros((2, 3)))
    assert sup.take_offer() is None and sup.replans == 1 and len(sup.log) == 1
    # Blocked again while a second search shortens its path: it gives way to a fresh search.
    sup.watch(False, EMPTY, p)
    sup.advance(p)
    assert sup.advance(p) is not None and sup.handed and len(started) == 2
    sup.watch(False, EMPTY, p)
    assert len(started) == 3 and sup.running and not sup.handed
