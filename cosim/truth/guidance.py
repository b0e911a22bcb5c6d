"""Heading targets: maneuvers flown as a sequence of headings (S-, SS- and single turns).

With a finite roll rate a timed S-turn does not end on its initial heading. :class:`HeadingLegs`
flies such maneuvers as heading targets instead: turn at the maneuver's rate to
``psi0 + offset``, then back to ``psi0``, with :func:`heading_capture_turn_rate` saturating the
command at the maneuver's rate and making it proportional to the heading error near each
target. An S-turn of whole duration ``D`` at rate ``w`` uses ``offset = w D / 2``, the heading
the kinematic S-turn reaches.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


def wrap_pi(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def heading_capture_turn_rate(
    heading_rad: float, target_rad: float, rate_rad_s: float, capture_time_s: float = 1.0
) -> float:
    """Turn-rate command that flies to ``target_rad`` at ``|rate_rad_s|`` and captures it.

    Far from the target the command is the maneuver's rate toward the target; within
    ``|rate_rad_s| * capture_time_s`` of it the command is the heading error over
    ``capture_time_s``, so the heading settles on the target with that time constant instead of
    overshooting by the roll-out. The error is taken as given, not wrapped: pass unwrapped
    headings for turns beyond 180 deg.
    """
    rate = abs(rate_rad_s)
    return min(max((target_rad - heading_rad) / capture_time_s, -rate), rate)


@dataclass
class HeadingLegs:
    """A maneuver flown as a sequence of heading targets, each at the maneuver's rate.

    ``offsets_rad`` are targets relative to the track at ``start_s`` (positive right), flown in
    order with :func:`heading_capture_turn_rate` at ``rate_rad_s``. A leg ends once the track is
    within ``switch_tolerance_rad`` of its target; the last target is then held. The track is
    unwrapped as it is fed in, so a maneuver may turn any number of times. Each leg reaches its
    target heading, so the maneuver lasts longer than its kinematic counterpart by about the
    roll-in and roll-out times, but passes through the kinematic headings and ends on the last.
    """

    start_s: float
    offsets_rad: tuple[float, ...]
    rate_rad_s: float
    capture_time_s: float = 1.0
    switch_tolerance_rad: float = math.radians(0.5)
    _initial: float | None = field(default=None, init=False, repr=False)
    _unwrapped: float | None = field(default=None, init=False, repr=False)
    _leg: int = field(default=0, init=False, repr=False)

    @classmethod
    def s_turn(cls, start_s, duration_s, rate_rad_s, **kw) -> HeadingLegs:
        """S-turn of whole ``duration_s``; ``rate_rad_s`` is signed, positive turns right first.

        The first target is ``rate * duration / 2``, the heading the kinematic S-turn reaches.
        """
        offset = rate_rad_s * duration_s / 2.0
        return cls(start_s, (offset, 0.0), abs(rate_rad_s), **kw)

    @classmethod
    def ss_turn(cls, start_s, duration_s, rate_rad_s, **kw) -> HeadingLegs:
        """Right-left-left-right (for a positive rate), the kinematic one's quarter headings."""
        offset = rate_rad_s * duration_s / 4.0
        return cls(start_s, (offset, 0.0, -offset, 0.0), abs(rate_rad_s), **kw)

    @classmethod
    def turn(cls, start_s, duration_s, rate_rad_s, **kw) -> HeadingLegs:
        """One turn through ``rate_rad_s * duration_s``."""
        return cls(start_s, (rate_rad_s * duration_s,), abs(rate_rad_s), **kw)

    @property
    def initial_heading_rad(self) -> float | None:
        """The (unwrapped) track at ``start_s``, once the maneuver has started."""
        return self._initial

    @property
    def on_last_leg(self) -> bool:
        return self._initial is not None and self._leg == len(self.offsets_rad) - 1

    def target_rad(self) -> float:
        """The current leg's (unwrapped) target heading."""
        return self._initial + self.offsets_rad[self._leg]

    def turn_rate(self, t_s: float, track_rad: float) -> float:
        """The turn-rate command at time ``t_s`` for the current (wrapped) track angle.

        Call it every step: it unwraps the track from one call to the next. (Written out with
        local names: the JSBSim flight calls it at 120 Hz. The arithmetic is that of
        :func:`wrap_pi`, :meth:`target_rad` and :func:`heading_capture_turn_rate`.)
        """
        unwrapped = self._unwrapped
        if unwrapped is None:
            unwrapped = track_rad
        else:
            unwrapped += (track_rad - unwrapped + math.pi) % _TWO_PI - math.pi
        self._unwrapped = unwrapped
        if t_s < self.start_s:
            return 0.0
        initial = self._initial
        if initial is None:
            initial = self._initial = unwrapped
        offsets, leg = self.offsets_rad, self._leg
        last = len(offsets) - 1
        while leg < last and abs(initial + offsets[leg] - unwrapped) < self.switch_tolerance_rad:
            leg += 1
        self._leg = leg
        rate = abs(self.rate_rad_s)
        return min(max((initial + offsets[leg] - unwrapped) / self.capture_time_s, -rate), rate)


_TWO_PI = 2.0 * math.pi
