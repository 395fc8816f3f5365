"""The simulated clock: the same services, topics and messages in lockstep virtual time.

With `LASP_CLOCK=sim` (`lasp bench --clock sim`) no node reads the wall clock for
anything it stamps or scores: every node's `now_us()` (shared/clock.py) returns the
virtual time V, which only the replayer moves, round by round, over the bus
(docs/architecture.md#6-time):

* `streams`: what a round counts (one publisher's key: a *stream*), the canonical order
  of the messages of one round, and who produces a stream;
* `member`: a node's side of the barrier (detector, compensators, scorer): wait for the
  round's messages, hand them to the service's loop in canonical order at time V, answer
  `done`;
* `conductor`: the replayer's side: call each round, collect the answers, drop a member
  that vanished or stopped answering, move V to the next event;
* `detector`: the detector worker in virtual time (busy, latest frame wins, latency from
  the profile or from its measured compute time).
"""

from .streams import SIM_ORIGIN_US

__all__ = ["SIM_ORIGIN_US"]
