"""Distributed estimate of lambda2 and v2 of the weighted Laplacian, one robot's share.

Power iteration with consensus, using one-hop messages only. Rounds are numbered; every
``n`` rounds (team size n) form one power step:

- round 0 of a step (power): y_i = x_i - eps sum_j A_ij (x_i - x_j) from the neighbours'
  x_j; robot i enters its terms (y_i, y_i^2, x_i^2, x_i (L x)_i, weighted degree) in its
  consensus table;
- rounds 1 .. n-1 (consensus by flooding): each robot merges its neighbours' tables; after
  n - 1 rounds every robot of a connected team holds every robot's terms, so the team
  sums are exact and identical on every robot;
- at the end: x_i = y_i - mean y (deflation), rescaled by a power of two common to all;
  v2_i = (y_i - mean y) / sqrt(n var y), the unit-norm estimate for the controller;
  lambda2 = sum(x L x) / sum(x^2), the Rayleigh quotient; the next eps = 0.5 / max degree
  keeps I - eps L positive semi-definite.

Why flooding rather than Metropolis averaging: averaging is inexact after a bounded
number of rounds on sparse graphs (a path of 8 mixes in ~n^2 rounds), and per-robot
errors in the deflation and the norm bend the vector the iteration converges on. With
exact sums the distributed iteration is the centralized one, step for step.

x is kept across control ticks (warm start). The estimate is ``trusted`` only after
``min_steps`` power steps since the last restart, with every robot's terms received in
the last step, and once lambda2 has settled; until then the controller must hold the
robot still. A change of team (liveliness) restarts the estimator under a new ``epoch``;
robots only combine values of the same epoch and round.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

Terms = tuple[float, float, float, float, float]
"""One robot's consensus terms: y, y^2, x^2, x (L x), weighted degree."""


@dataclass(frozen=True)
class EstimatorVars:
    """What a robot shares each round."""

    robot_id: int
    epoch: int
    """Team membership version: only robots with the same epoch are combined."""
    round: int
    x: float
    """Iterate component (used in the power round)."""
    table: dict[int, Terms]
    """Consensus terms of every robot heard of so far in this power step."""


@dataclass(frozen=True)
class EstimatorParams:
    """Tuning of the estimator."""

    eps_scale: float = 0.5
    min_steps: int = 6
    """Power steps after a restart before the estimate may be trusted."""
    settle_rel: float = 0.01
    """Trusted once lambda2 moved less than this (relative) over the last ``settle_window`` steps."""
    settle_window: int = 3


@dataclass
class FiedlerEstimator:
    """One robot's estimator state (no I/O, no clock)."""

    robot_id: int
    team_size: int
    rng: np.random.Generator
    params: EstimatorParams = field(default_factory=EstimatorParams)
    epoch: int = 0
    round: int = 0
    x: float = 0.0
    lambda2: float = 0.0
    """Latest lambda2 estimate (>= 0)."""
    complete: bool = False
    """The last power step had every robot's terms."""
    _y: float = 0.0
    _v2: float = 0.0
    _eps: float = 0.0
    _table: dict[int, Terms] = field(default_factory=dict)
    _history: deque[float] = field(default_factory=deque)
    _steps: int = 0

    def __post_init__(self) -> None:
        self.restart(self.team_size, self.epoch)

    @property
    def period(self) -> int:
        """Rounds per power step (n - 1 flooding rounds cover any connected team of n)."""
        return max(self.team_size, 2)

    def restart(self, team_size: int, epoch: int) -> None:
        """Begin again for a team of ``team_size`` robots (membership version ``epoch``)."""
        if team_size < 1:
            raise ValueError(f"team_size: must be >= 1, got {team_size}")
        self.team_size = team_size
        self.epoch = epoch
        self.round = 0
        # A random start has a component along v2 with probability 1.
        self.x = float(self.rng.normal())
        self._y = self.x
        self._v2 = 0.0
        self._eps = self.params.eps_scale / max(team_size - 1, 1)
        self._table = {}
        self.lambda2 = 0.0
        self.complete = False
        self._history.clear()
        self._steps = 0

    def vars(self) -> EstimatorVars:
        """The variables to send to the neighbours for the current round."""
        return EstimatorVars(self.robot_id, self.epoch, self.round, self.x, dict(self._table))

    def update(self, weights: dict[int, float], neighbours: dict[int, EstimatorVars]) -> None:
        """Advance one round from the neighbours' variables of the same epoch and round.

        ``weights`` maps neighbour id to A_ij (missing = 0). Neighbours with another epoch
        or round are ignored this round.
        """
        peers = [
            v for j, v in neighbours.items() if j != self.robot_id and v.epoch == self.epoch and v.round == self.round
        ]
        phase = self.round % self.period
        if phase == 0:
            self._power(weights, peers)
        else:
            for v in peers:
                for rid, terms in v.table.items():
                    self._table.setdefault(rid, terms)
        if phase == self.period - 1:
            self._finish_step()
        self.round += 1

    def _power(self, weights: dict[int, float], peers: list[EstimatorVars]) -> None:
        lx = sum(float(weights.get(v.robot_id, 0.0)) * (self.x - v.x) for v in peers)
        degree = sum(float(weights.get(v.robot_id, 0.0)) for v in peers)
        self._y = self.x - self._eps * lx
        self._table = {self.robot_id: (self._y, self._y * self._y, self.x * self.x, self.x * lx, degree)}

    def _finish_step(self) -> None:
        n = self.team_size
        self.complete = len(self._table) == n
        terms = np.array(list(self._table.values()))
        k = terms.shape[0]
        sum_y, sum_y2, sum_x2, sum_xlx = (float(s) for s in terms[:, :4].sum(axis=0))
        mean_y = sum_y / k
        var = sum_y2 / k - mean_y * mean_y
        self._steps += 1
        if n >= 2 and var > 0.0 and sum_x2 > 0.0:
            self.lambda2 = max(sum_xlx / sum_x2, 0.0)
            self._v2 = (self._y - mean_y) / math.sqrt(k * var)
            deflated = np.array(terms[:, 0]) - mean_y
            # Same table on every robot -> same shift on every robot.
            shift = math.floor(math.log2(float(np.max(np.abs(deflated))) or 1.0))
            self.x = math.ldexp(self._y - mean_y, -shift)
            self._eps = self.params.eps_scale / max(float(terms[:, 4].max()), 1e-9)
        self._history.append(self.lambda2)
        while len(self._history) > self.params.settle_window:
            self._history.popleft()

    @property
    def v2(self) -> float:
        """This robot's component of the unit-norm v2 estimate."""
        return self._v2

    @property
    def trusted(self) -> bool:
        """Enough complete power steps since the last restart and lambda2 has settled."""
        if self.team_size < 2 or not self.complete or self._steps < self.params.min_steps:
            return False
        if len(self._history) < self.params.settle_window:
            return False
        hist = np.array(self._history)
        scale = max(abs(float(hist[-1])), 1e-9)
        return bool(np.ptp(hist) / scale <= self.params.settle_rel)
