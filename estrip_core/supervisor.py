"""When the strip falls back on the global planner (paper §1), and what comes of it.

The supervisor watches the strip's certificate: after ``replan_after`` uncertified updates it
starts a search, gives it ``replan_slice`` of time in each later update (at least
``COLLIDING_SLICE`` while the strip runs through an obstacle; the library stays thread-free: the
planner is incremental), and hands the strip the path it finds. A search that
finds nothing within ``replan_budget`` is reported ``failed`` and the next one waits
``REPLAN_BACKOFF`` times longer; one that is no longer needed (the strip was certified again)
is cancelled, unless the user asked for it.

A search may hand its first path over before shortening it (:attr:`Search.first_path`): the
strip follows it at once (a recovery does not wait for the shortcuts), the search goes on
shortening it in later slices, and the shortened path is then *offered* (:meth:`take_offer`), a
route the strip switches to only when it is certified and cheaper, as any other.
"""

from __future__ import annotations

import inspect
import weakref
from collections import deque
from collections.abc import Callable
from typing import Protocol

import numpy as np

from .obstacles import ObstacleSet
from .params import StripParams
from .status import PlannerStatus, SearchStatus

#: After a failed replanning attempt, the next starts after this many times ``replan_after``.
REPLAN_BACKOFF = 10

#: The least slice [s] a search gets in an update whose strip collides (``replan_slice`` when
#: that is longer). Such a strip holds the robot and has nothing certified to offer, and its own
#: update (2-5 ms in clutter) only spaces the slices out: measured on 15 layouts of the
#: reaction bench, the strip's own updates were a third of a recovery with 4 ms slices.
COLLIDING_SLICE = 0.016


class Search(Protocol):
    """An incremental planner search (:class:`~estrip_core.planner.RRTConnect`)."""

    path: np.ndarray | None
    status: SearchStatus

    @property
    def first_path(self) -> np.ndarray | None:
        """A certified path to hand over before the search ends (None: wait for :attr:`path`)."""

    def advance(self, budget: float) -> SearchStatus: ...

    def summary(self) -> dict: ...


#: Starts a search from the strip as it stands: ``(world, params, seed) -> Search``.
SearchFactory = Callable[[ObstacleSet, StripParams, int], Search]


#: Summaries of finished searches kept (:attr:`ReplanSupervisor.log`): the newest ones.
LOG_LENGTH = 200


class ReplanSupervisor:
    """The replanning state machine of one strip.

    Args:
        start_search: makes a search (a new planner for the current world).
    """

    def __init__(self, start_search: SearchFactory):
        # A strip's bound method would make strip and supervisor keep each other alive (a cycle
        # only the full garbage collection frees, with every array of the strip): hold it weakly.
        self._factory: Callable[[], SearchFactory | None] = (
            weakref.WeakMethod(start_search) if inspect.ismethod(start_search) else (lambda: start_search)
        )
        self.reset()

    def reset(self) -> None:
        self.replans = 0
        """Paths handed to the strip so far."""
        self.failures = 0
        """Searches that found nothing within their budget."""
        self.log: deque[dict] = deque(maxlen=LOG_LENGTH)
        """One summary per finished search (timings), the last ``LOG_LENGTH``: a live app runs for days."""
        self.search: Search | None = None
        """The running search, if any."""
        self.status = PlannerStatus.IDLE
        self.requested = False  # the running search was asked for (replan()), not started by the fallback
        self._offer: np.ndarray | None = None
        self._uncertified = 0  # consecutive uncertified updates (negative: backing off after a failure)
        self._colliding = False  # a configuration of the strip collided in the last update

    @property
    def handed(self) -> bool:
        """The running search's first path was handed over (the supervisor hands it over as soon
        as it appears): the search only shortens it now."""
        return self.search is not None and self.search.first_path is not None

    @property
    def running(self) -> bool:
        """A search for a path runs (not one only shortening a path it handed over)."""
        return self.search is not None and not self.handed

    def advance(self, params: StripParams) -> np.ndarray | None:
        """Give the running search its slice; returns the path it found (status ``replanned``), or None."""
        if self.search is None:
            if self.status == PlannerStatus.REPLANNED:
                self.status = PlannerStatus.IDLE
            return None
        handed = self.handed  # before this slice
        budget = max(params.replan_slice, COLLIDING_SLICE) if self._colliding and not handed else params.replan_slice
        status = self.search.advance(budget)
        if status == SearchStatus.PLANNING:
            first = self.search.first_path
            if first is None or handed:
                return None
            # Followed now; the search goes on shortening it.
            self.replans += 1
            self.status = PlannerStatus.REPLANNED
            self.requested = False
            return first
        self.log.append(self.search.summary())
        self.requested = False
        search, self.search = self.search, None  # its trees go (only the summary and the path are kept)
        if status == SearchStatus.FOUND and handed:
            self._offer = search.path  # the shortened path: a candidate route, not a new strip
            return None
        if status == SearchStatus.FOUND:
            self.replans += 1
            self.status = PlannerStatus.REPLANNED
            return search.path
        if handed:  # shortening ran out of budget: the path handed over stands
            return None
        self.failures += 1
        self.status = PlannerStatus.FAILED
        self._uncertified = -REPLAN_BACKOFF * max(params.replan_after, 1)  # retry later
        return None

    def watch(self, certified: bool, world: ObstacleSet, params: StripParams, colliding: bool = False) -> None:
        """After an update: start a search after ``replan_after`` uncertified updates, or at once
        when a configuration collides (the strip needs many updates to deform out of an
        obstacle, if it can at all); cancel one on recovery (unless it was requested). While the
        strip collides, the search gets at least ``COLLIDING_SLICE`` per update."""
        self._colliding = colliding
        if certified:
            self._uncertified = 0
            if self.handed:  # the strip follows the search's path: let it finish shortening
                return
            if not self.requested and (self.search is not None or self.status == PlannerStatus.FAILED):
                self.search, self.status = None, PlannerStatus.IDLE
            return
        self._uncertified += 1
        due = self._uncertified >= params.replan_after or (colliding and self._uncertified > 0)
        if due and self.handed:  # blocked again while shortening an earlier path: search afresh
            self.search = None
        if params.replan_after > 0 and self.search is None and due:
            self._start(world, params, requested=False)

    def take_offer(self) -> np.ndarray | None:
        """The shortened path of a search whose first path was handed over, once (else None)."""
        offer, self._offer = self._offer, None
        return offer

    def request(self, world: ObstacleSet, params: StripParams) -> bool:
        """Start a search now, at the user's request; False (nothing changes) when one runs already
        (other than one shortening a path it handed over: that one gives way)."""
        if self.search is not None and not self.handed:
            return False
        self._start(world, params, requested=True)
        return True

    def _start(self, world: ObstacleSet, params: StripParams, requested: bool) -> None:
        factory = self._factory()
        if factory is None:  # its strip is gone
            return
        self.search = factory(world, params, self.replans + self.failures)
        self.status = PlannerStatus.PLANNING
        self.requested = requested
        if self.search.status == SearchStatus.FAILED:
            self.advance(params)  # it could not start (the robot or the goal in collision): say so now
