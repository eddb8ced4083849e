"""Distributed estimate of lambda2 and v2 of the weighted Laplacian, one robot's share.

Power iteration with consensus, using one-hop messages only. Every round each robot
takes one power step on P = I - eps L from its neighbours' last x_j:
x_i <- x_i - eps sum_j A_ij (x_i - x_j). Rounds come in periods of n (team size n):

- at the start of a period a robot snapshots its terms (x_i, x_i^2, x_i (L x)_i, weighted
  degree) into a table; over the next n - 1 rounds the robots flood their tables (merge
  the neighbours'), so at the end every robot of a connected team holds every robot's
  snapshot and the team sums are exact and identical everywhere;
- at the end of the period: lambda2 = x^T L x / |x - mean x|^2 of the snapshot (the
  Rayleigh quotient; L 1 = 0), v2_i = (x_i - mean) / |x - mean| is the unit-norm
  estimate for the controller (one period old), the current x is deflated by the same
  mean (P keeps the mean, so this removes drift exactly) and rescaled by a power of two
  common to all robots; eps = 0.499 / (max weighted degree) keeps P positive semi-definite.

Why flooding rather than Metropolis averaging: averaging is inexact after a bounded
number of rounds on sparse graphs (a path of 8 mixes in ~n^2 rounds), and per-robot
errors in the deflation and the norm bend the vector the iteration converges on. With
exact sums and common scaling the iterate is the centralized one, step for step.

x is kept across control ticks (warm start). The estimate is ``trusted`` only after
``min_periods`` complete periods since the last restart and while the iterate is near an
eigenvector (relative residual |L x - lambda2 x| / (lambda2 |x|) below ``residual_tol``);
until then the controller must hold the robot still. A change of team (liveliness)
restarts the estimator under a new ``epoch``; robots only combine values of the same
epoch and round.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

COLLAPSED_NORM2 = 1e-20
"""Per robot: a snapshot |x - mean x|^2 at most this (x is rescaled to O(1) each period) has collapsed."""

Terms = tuple[float, float, float, float, float]
"""One robot's snapshot terms: x, x^2, x (L x), (L x)^2, weighted degree."""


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
    """Snapshot terms of every robot heard of so far in this period."""
    row: dict[int, float] | None = None
    """The sender's own A_ji by neighbour j: receivers use (A_ij + A_ji) / 2, so both ends of an
    edge step with the same weight even when their own values differ (stale gamma, timing).
    None: not sent; the receiver uses its own A_ij."""


@dataclass(frozen=True)
class EstimatorParams:
    """Tuning of the estimator."""

    eps_scale: float = 0.499
    """eps = eps_scale / (max weighted degree). Below 0.5: at 0.5 a pair of robots (lambda2 = 2 A_01 =
    2 x degree) has eps lambda2 = 1, P annihilates v2 in one step and the estimate froze at its first
    value (measured: a 2-robot team kept lambda2 = 1.977 while the true value moved)."""
    min_periods: int = 3
    """Complete periods after a restart before the estimate may be trusted."""
    residual_tol: float = 0.1
    """Trusted while |L x - lambda2 x| <= residual_tol lambda2 |x| (x near an eigenvector)."""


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
    residual: float = math.inf
    """Relative eigen-residual of the last complete snapshot."""
    complete: bool = False
    """The last period had every robot's terms."""
    _v2: float = 0.0
    _v2_all: dict[int, float] = field(default_factory=dict)
    _snap_x: float = 0.0
    _eps: float = 0.0
    _table: dict[int, Terms] = field(default_factory=dict)
    _table_period: int = -1
    """Period index (round // period) the table belongs to."""
    _snap_on_time: bool = False
    """The table's own snapshot was taken at the period's first round (not late)."""
    _steps: int = 0
    _row: dict[int, float] | None = None

    def __post_init__(self) -> None:
        self.restart(self.team_size, self.epoch)

    @property
    def period(self) -> int:
        """Rounds per period (n - 1 flooding rounds cover any connected team of n)."""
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
        self._snap_x = self.x
        self._v2 = 0.0
        self._v2_all = {}
        self._eps = self.params.eps_scale / max(team_size - 1, 1)
        self._table = {}
        self._table_period = -1
        self._snap_on_time = False
        self.lambda2 = 0.0
        self.residual = math.inf
        self.complete = False
        self._steps = 0

    def vars(self) -> EstimatorVars:
        """The variables to send to the neighbours for the current round."""
        return EstimatorVars(self.robot_id, self.epoch, self.round, self.x, dict(self._table),
                             None if self._row is None else dict(self._row))

    def set_row(self, weights: dict[int, float]) -> None:
        """This robot's A_ij by neighbour, sent with the next variables (for symmetric weights)."""
        self._row = {int(j): float(w) for j, w in weights.items()}

    def update(self, weights: dict[int, float], neighbours: dict[int, EstimatorVars]) -> None:
        """Advance one round from the neighbours' variables of the same epoch and round.

        ``weights`` maps neighbour id to A_ij (missing = 0). Neighbours with another epoch
        or round are ignored this round. The caller may jump ``round`` forward (a robot
        that skipped control ticks); a period whose start this robot missed is flooded
        but not used, and the next period starts clean.
        """
        peers = [
            v for j, v in neighbours.items() if j != self.robot_id and v.epoch == self.epoch and v.round == self.round
        ]
        phase = self.round % self.period
        # Symmetric weights: the mean of both ends' values (a neighbour silent this round: our half).
        weights = {
            v.robot_id: float(weights.get(v.robot_id, 0.0)) if v.row is None
            else 0.5 * (float(weights.get(v.robot_id, 0.0)) + float(v.row.get(self.robot_id, 0.0)))
            for v in peers
        }
        lx = sum(w * (self.x - v.x) for v, w in zip(peers, weights.values(), strict=True))
        period_index = self.round // self.period
        if phase == 0 or period_index != self._table_period:
            degree = sum(float(weights.get(v.robot_id, 0.0)) for v in peers)
            self._snap_x = self.x
            self._table_period = period_index
            self._snap_on_time = phase == 0
            # A late snapshot is from a later power step than the others': keep it out of
            # every table (they come out incomplete, so nobody uses this period), but still
            # forward the others' terms.
            own = {self.robot_id: (self.x, self.x * self.x, self.x * lx, lx * lx, degree)}
            self._table = own if self._snap_on_time else {}
        if phase != 0:
            for v in peers:
                for rid, terms in v.table.items():
                    self._table.setdefault(rid, terms)
        self.x -= self._eps * lx
        if phase == self.period - 1:
            self._finish_period()
        self.round += 1

    def _finish_period(self) -> None:
        n = self.team_size
        if not self._snap_on_time:
            # This robot's snapshot is from a later power step than the others': unusable.
            self.complete = False
            return
        self.complete = len(self._table) == n
        terms = np.array(list(self._table.values()))
        k = terms.shape[0]
        sum_x, sum_x2, sum_xlx, sum_lx2 = (float(s) for s in terms[:, :4].sum(axis=0))
        mean = sum_x / k
        norm2 = sum_x2 - k * mean * mean
        self._steps += 1
        if n >= 2 and norm2 <= COLLAPSED_NORM2 * k:
            # The iterate has no non-constant part left: P = I - eps L can annihilate v2 (a pair has
            # eps lambda2 = 1), and after a partition heals each side's x may be 0. Its Rayleigh
            # quotient means nothing: untrusted, and start again from a random x. Every robot holds
            # the same table, so all of them do this at the same round.
            self.residual = math.inf
            self.x = float(self.rng.normal())
            return
        if n >= 2 and norm2 > 0.0:
            self.lambda2 = max(sum_xlx / norm2, 0.0)
            # |L x - lambda x| / (lambda |x|): how far the iterate is from an eigenvector.
            spread = max(sum_lx2 / norm2 - self.lambda2**2, 0.0)
            self.residual = math.sqrt(spread) / max(self.lambda2, 1e-12)
            self._v2 = (self._snap_x - mean) / math.sqrt(norm2)
            self._v2_all = {rid: (t[0] - mean) / math.sqrt(norm2) for rid, t in self._table.items()}
            # Same table on every robot -> same shift on every robot.
            shift = math.floor(math.log2(float(np.max(np.abs(terms[:, 0] - mean)))))
            self.x = math.ldexp(self.x - mean, -shift)
            top_degree = float(terms[:, 4].max())
            if top_degree > 1e-9:
                # (A period with no edges at all, as before the first neighbour states,
                # keeps the old step: eps ~ 1 / 0 would blow the iterate up.)
                self._eps = self.params.eps_scale / top_degree

    @property
    def v2(self) -> float:
        """This robot's component of the unit-norm v2 estimate."""
        return self._v2

    def v2_of(self, robot_id: int) -> float | None:
        """Robot ``robot_id``'s component of the same unit-norm v2 estimate (None if unheard)."""
        return self._v2_all.get(robot_id)

    @property
    def trusted(self) -> bool:
        """Enough complete periods since the last restart, and the iterate is near an eigenvector.

        The residual test, not a "lambda2 stopped changing" test: in motion lambda2 moves
        by design, and a converged iterate tracks it.
        """
        if self.team_size < 2 or not self.complete or self._steps < self.params.min_periods:
            return False
        return self.residual <= self.params.residual_tol
