"""The thread count of a CPU engine, chosen by timing its own steps.

Whether more threads pay depends on the system and on the machine: each step has three
barriers (a thread that waits longer than a bounded spin sleeps and must be woken), a short bed
has few chunks of the force loop to share out (each spans at least two cell layers), and another
process on the machine takes cores away. On 2 cores, two threads were 1.6 times faster than one
for the tiny preset's 2,000 particles in a tall bed, but 0.3–0.7 times as fast for 250–2,000
particles in a thin one (docs/performance.md). A rule on N alone cannot tell these apart; a
measurement can.

The tuner runs rounds: trials of every candidate count, interleaved in :data:`PASSES` passes
(the incumbent first: A B A B A B, so that a drift of the machine's speed hits both alike), each
trial sized to take about :data:`TRIAL_SECONDS` (at least :data:`MIN_TRIAL_STEPS` steps); at the
start, :data:`WARM_UP_STEPS` on each count only warm it up (its threads start) and are not
compared. A count is judged by its fastest trial of the round: on a VM the noise only ever slows
a trial (the hypervisor steals the core, another process takes it, a rebuild falls into it), so
the fastest of three is the least disturbed, and one unlucky trial does not decide. Then the
fastest count (the incumbent unless another is :data:`SWITCH_MARGIN` faster) runs alone for an
exploitation period: :data:`EXPLOIT_SECONDS` after a switch, doubling after each round that kept
the same count up to :data:`MAX_EXPLOIT_SECONDS`, and stretched towards the round's losing trials
divided by :data:`TRIAL_SHARE` (at most doubling from one round to the next), so trials take
~5 % of the time even when one count is pathologically slow. Every round is a re-trial: a round
that chose wrongly (a burst that slowed all of one count's trials) is undone by the next one,
:data:`EXPLOIT_SECONDS` later. The engine's results do not depend on its thread count (bitwise),
so tuning changes only the speed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

TRIAL_SECONDS = 0.05
PASSES = 3
MIN_TRIAL_STEPS = 5  # large systems: at N = 100,000 a step takes ~25 ms, and 20-step trials were 17 % of a 1,000-step run
WARM_UP_STEPS = 5
EXPLOIT_SECONDS = 2.0
MAX_EXPLOIT_SECONDS = 32.0
SWITCH_MARGIN = 1.05
TRIAL_SHARE = 0.05  # at most this share of the time in losing trials


def candidate_counts(cores: int) -> tuple[int, ...]:
    """1, the powers of two below ``cores``, and ``cores``."""
    counts = {1, cores}
    k = 2
    while k < cores:
        counts.add(k)
        k *= 2
    return tuple(sorted(counts))


@dataclass
class _Segment:
    threads: int
    steps: int
    trial: bool
    budget: float = math.inf  # s: an exploitation ends after this much wall time, even if early
    counted: bool = True      # False for a warm-up trial
    done: int = 0
    particle_steps: float = 0.0
    seconds: float = 0.0


class ThreadTuner:
    """Which thread count to run next and for how many steps; told what each segment took.

    ``plan(n)`` → (threads, steps) for a system of n particles; the caller runs at most that
    many steps with that many threads (fewer if it has fewer left) and reports them with
    ``record(steps, particle_steps, seconds)``; a segment cut short goes on at the next plan.
    """

    def __init__(self, cores: int):
        self.candidates = candidate_counts(max(1, int(cores)))
        self.best = self.candidates[-1]
        self.rates: dict[int, float] = {}       # particle-steps per second, last measured
        self._round: list[tuple[int, bool]] = []  # trials to run: (threads, counted)
        self._fastest: dict[int, float] = {}    # this round: threads → its fastest trial (particle-steps/s)
        self._trial_seconds: dict[int, float] = {}  # this round: threads → seconds in its trials
        self._new_round(warm_up=True)
        self._exploit = EXPLOIT_SECONDS
        self._exploit_seconds = self._exploit
        self._segment: _Segment | None = None

    def plan(self, n: int) -> tuple[int, int]:
        if self._segment is None:
            self._segment = self._next(max(int(n), 1))
        return self._segment.threads, self._segment.steps - self._segment.done

    def record(self, steps: int, particle_steps: float, seconds: float) -> None:
        segment = self._segment
        segment.done += steps
        segment.particle_steps += particle_steps
        segment.seconds += seconds
        if segment.done >= segment.steps or segment.seconds >= segment.budget:
            self._segment = None
            self._finish(segment)

    def _steps_for(self, threads: int, seconds: float, n: int, least: int) -> int:
        rate = self.rates.get(threads)
        return least if rate is None else max(least, int(seconds * rate / n))

    def _new_round(self, warm_up: bool = False) -> None:
        if len(self.candidates) == 1:
            return
        order = [self.best] + [t for t in reversed(self.candidates) if t != self.best]
        self._round = ([(t, False) for t in order] if warm_up else []) + [(t, True) for t in order * PASSES]

    def _next(self, n: int) -> _Segment:
        if self._round:
            threads, counted = self._round.pop(0)
            steps = self._steps_for(threads, TRIAL_SECONDS, n, MIN_TRIAL_STEPS) if counted else WARM_UP_STEPS
            return _Segment(threads, steps, True, counted=counted)
        steps = self._steps_for(self.best, self._exploit_seconds, n, MIN_TRIAL_STEPS)
        return _Segment(self.best, steps, False, budget=self._exploit_seconds)

    def _finish(self, segment: _Segment) -> None:
        if segment.seconds > 0 and segment.particle_steps > 0:
            self.rates[segment.threads] = segment.particle_steps / segment.seconds
        if not segment.trial:
            self._new_round()
            return
        if segment.counted:
            t = segment.threads
            rate = segment.particle_steps / segment.seconds if segment.seconds > 0 else 0.0
            self._fastest[t] = max(self._fastest.get(t, 0.0), rate)
            self._trial_seconds[t] = self._trial_seconds.get(t, 0.0) + segment.seconds
        if self._round:
            return
        rate = self._fastest
        fastest = max(rate, key=rate.get)
        if fastest != self.best and rate[fastest] > SWITCH_MARGIN * rate.get(self.best, 0.0):
            self.best = fastest
            self._exploit = EXPLOIT_SECONDS
        else:
            self._exploit = min(2 * self._exploit, MAX_EXPLOIT_SECONDS)
        losing = sum(s for t, s in self._trial_seconds.items() if t != self.best)
        # stretched for a count whose trials are slow, but at most doubled per round: trials that
        # were slow by bad luck do not buy a long exploitation of the wrong count
        self._exploit_seconds = max(self._exploit, min(losing / TRIAL_SHARE, 2 * self._exploit_seconds))
        self._fastest = {}
        self._trial_seconds = {}
