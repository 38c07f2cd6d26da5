"""Who drives each camera now (pure: no clock, no threads, no I/O).

Every party that wants to drive a camera puts a :class:`Claim` on it; the camera's
owner is the claim with the highest rank::

    TOUR  <  MAINTENANCE  <  PAUSE  <  ALARM  <  MANUAL  <  ALARM_OVER_MANUAL  <  SAFETY

An alarm ranks over a pause (a site paused for the night still answers its PIRs) and
under manual control, unless the site declares it ``rank: above-manual``: then an
operator cannot take its cameras while it is on. Within a rank a higher ``priority``
wins (tours declare priorities between themselves), and at equal rank and priority
the newer claim wins. A claim that is outranked is not removed: it waits underneath,
and when the claim above it ends (released or lapsed) it becomes the owner again.
What "resume" means for a tour (its next step, never a replay of the steps it missed)
is the runner's business; this module only reports each change of owner as a
:class:`Handover`.

A manual claim lapses after ``lapse_after`` seconds without a command (the site's
resume-after timeout); a hold with a duration ends at ``until``; a hold without one
lasts until released. Times are the caller's monotonic seconds, passed in, so tests
drive the table with a fake clock.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, replace


class Rank(enum.IntEnum):
    """Kinds of owner, lowest first."""

    TOUR = 0
    MAINTENANCE = 1
    PAUSE = 2  # a site-wide (or per camera) pause: tours and jobs wait under it
    ALARM = 3  # an alarm's preset: over tours, jobs and pauses, under an operator
    MANUAL = 4
    ALARM_OVER_MANUAL = 5  # an alarm the site ranks above manual control
    SAFETY = 6

    @property
    def word(self) -> str:
        """The owner's kind as status shows it: both alarm ranks are an ``alarm``."""
        return "alarm" if self in (Rank.ALARM, Rank.ALARM_OVER_MANUAL) else self.name.lower()


@dataclass(frozen=True, slots=True)
class Claim:
    """One party's wish to drive one camera."""

    camera: str
    rank: Rank
    holder: str
    since: float
    priority: int = 0
    #: seconds of silence after which the claim lapses (None: never lapses that way)
    lapse_after: float | None = None
    #: absolute monotonic end of the claim (None: open-ended)
    until: float | None = None
    #: last command under this claim; a timed action counts until it ends
    last_activity: float = 0.0

    @property
    def expires_at(self) -> float | None:
        """When this claim ends by itself, or None if only a release ends it."""
        ends = []
        if self.lapse_after is not None:
            ends.append(max(self.last_activity, self.since) + self.lapse_after)
        if self.until is not None:
            ends.append(self.until)
        return min(ends) if ends else None

    def _order(self) -> tuple[int, int, float]:
        return (int(self.rank), self.priority, self.since)


@dataclass(frozen=True, slots=True)
class Handover:
    """The owner of ``camera`` changed from ``before`` to ``after`` (either may be None)."""

    camera: str
    before: Claim | None
    after: Claim | None
    reason: str  # "claimed", "released", "lapsed"


class Ownership:
    """The claims on every camera and the owner each one yields."""

    def __init__(self) -> None:
        self._claims: dict[str, dict[str, Claim]] = {}
        # The engine asks for the next expiry on every wake-up; claims change far less.
        self._expiry: float | None = None
        self._expiry_known = True

    # queries -----------------------------------------------------------------

    def owner(self, camera: str) -> Claim | None:
        """The claim that drives ``camera`` now, or None."""
        claims = self._claims.get(camera)
        if not claims:
            return None
        return max(claims.values(), key=Claim._order)

    def claims(self, camera: str) -> list[Claim]:
        """Every claim on ``camera``, owner first."""
        return sorted(self._claims.get(camera, {}).values(), key=Claim._order, reverse=True)

    def claim_of(self, camera: str, holder: str) -> Claim | None:
        return self._claims.get(camera, {}).get(holder)

    def drives(self, camera: str, holder: str) -> bool:
        """True if ``holder`` owns ``camera`` now."""
        owner = self.owner(camera)
        return owner is not None and owner.holder == holder

    def cameras(self) -> list[str]:
        return sorted(camera for camera, claims in self._claims.items() if claims)

    def next_expiry(self) -> float | None:
        """The earliest instant at which some claim ends by itself."""
        if not self._expiry_known:
            ends = [
                end
                for claims in self._claims.values()
                for claim in claims.values()
                if (end := claim.expires_at) is not None
            ]
            self._expiry = min(ends) if ends else None
            self._expiry_known = True
        return self._expiry

    # changes -----------------------------------------------------------------

    def claim(
        self,
        camera: str,
        rank: Rank,
        holder: str,
        now: float,
        *,
        priority: int = 0,
        lapse_after: float | None = None,
        until: float | None = None,
    ) -> Handover | None:
        """Put (or renew) ``holder``'s claim on ``camera``; the handover if the owner changed.

        Renewing keeps the original ``since``, so a renewal does not leapfrog an equal
        claim that came in between.
        """
        if lapse_after is not None and lapse_after <= 0:
            raise ValueError("lapse_after must be positive")
        self._expiry_known = False
        before = self.owner(camera)
        claims = self._claims.setdefault(camera, {})
        old = claims.get(holder)
        since = old.since if old is not None else now
        claims[holder] = Claim(
            camera=camera,
            rank=rank,
            holder=holder,
            since=since,
            priority=priority,
            lapse_after=lapse_after,
            until=until,
            last_activity=now,
        )
        return self._handover(camera, before, "claimed")

    def touch(self, camera: str, holder: str, at: float) -> bool:
        """Count a command by ``holder`` (busy until ``at``); False if it holds no claim."""
        claim = self.claim_of(camera, holder)
        if claim is None:
            return False
        if at > claim.last_activity:
            self._claims[camera][holder] = replace(claim, last_activity=at)
            self._expiry_known = False
        return True

    def release(self, camera: str, holder: str) -> Handover | None:
        """Drop ``holder``'s claim on ``camera``; the handover if the owner changed."""
        claims = self._claims.get(camera)
        if not claims or holder not in claims:
            return None
        self._expiry_known = False
        before = self.owner(camera)
        del claims[holder]
        return self._handover(camera, before, "released")

    def release_holder(self, holder: str) -> list[Handover]:
        """Drop ``holder``'s claims on every camera."""
        changes = []
        for camera in list(self._claims):
            change = self.release(camera, holder)
            if change is not None:
                changes.append(change)
        return changes

    def expire(self, now: float) -> list[Handover]:
        """Drop every claim that has ended by ``now``; the resulting handovers."""
        changes = []
        for camera, claims in self._claims.items():
            ended = [
                h for h, c in claims.items() if (end := c.expires_at) is not None and end <= now
            ]
            if not ended:
                continue
            self._expiry_known = False
            before = self.owner(camera)
            # A claim whose own end came (a hold "for 10m") ran out; one silent for its
            # lapse time (a manual session nobody used) lapsed.
            ran_out = before is not None and before.holder in ended and before.until is not None
            ran_out = ran_out and before is not None and before.expires_at == before.until
            for holder in ended:
                del claims[holder]
            change = self._handover(camera, before, "ran out" if ran_out else "lapsed")
            if change is not None:
                changes.append(change)
        return changes

    def _handover(self, camera: str, before: Claim | None, reason: str) -> Handover | None:
        after = self.owner(camera)
        before_key = None if before is None else before.holder
        after_key = None if after is None else after.holder
        if before_key == after_key:
            return None
        return Handover(camera=camera, before=before, after=after, reason=reason)
