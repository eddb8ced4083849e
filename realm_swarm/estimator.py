"""Distributed estimate of lambda2 and v2 of the weighted Laplacian, one robot's share.

Power iteration with consensus, using one-hop messages only. Every round each robot
takes one power step on P = I - eps L from its neighbours' last x_j:
x_i <- x_i - eps sum_j A_ij (x_i - x_j). Rounds come in periods of n (team size n):

- at the start of a period a robot snapshots its terms (x_i, x_i^2, x_i (L x)_i, weighted
  degree) into a table; over the next n - 1 rounds the robots flood their tables (merge
  the neighbours'), so at the end every robot of a connected team holds every robot's
  snapshot and the team sums are exact and identical everywhere;
- at the end of the period a robot with the complete table computes the period's
  ``PeriodResult``: lambda2 = x^T L x / |x - mean x|^2 of the snapshot (the Rayleigh
  quotient; L 1 = 0), the snapshot mean, |x - mean|^2 and max |x - mean|; v2_i =
  (x_i - mean) / |x - mean| is the unit-norm estimate for the controller (one period old);
- results flood too (each robot sends its last few), so a robot whose table came out
  incomplete (a lost message) takes the identical result from a neighbour a round later;
- the result of period p deflates the iterate at the start of period p + 1 (the robot that
  takes it from a neighbour: when it arrives): x <- (x - mean) 2^-shift (P keeps the mean,
  so this removes drift; the power of two is common to all), and eps = 0.499 / (max
  weighted degree), at most ``max_step`` / lambda2, from then on. A robot that deflates
  after taking its snapshot of the period converts its own terms (x' = (x - mean) 2^-shift,
  (L x)' = (L x) 2^-shift) and floods them anew, so a result one round late does not spoil
  the next period.

Why flooding rather than Metropolis averaging: averaging is inexact after a bounded
number of rounds on sparse graphs (a path of 8 mixes in ~n^2 rounds), and per-robot
errors in the deflation and the norm bend the vector the iteration converges on. With
exact sums and common scaling the iterate is the centralized one, step for step.

Lost and late messages (a lossy radio): a neighbour whose variables for this round are
missing is stepped with the last ones heard from it, at most ``reuse_rounds`` rounds old
(the caller says whose may be reused: neighbours whose state is within the age limit).
That is only close to the current value while x changes slowly per round, hence the cap
eps lambda2 <= ``max_step`` (a well-connected team otherwise has 1 - eps lambda2 ~ 0.3).
Every x carries its deflation generation ``gen`` (the period of the last result applied);
a value of an older generation is carried forward through the deflations applied since,
one of a generation this robot cannot reach is not used. Snapshots of different
generations never meet in one table.

x is kept across control ticks (warm start). The estimate is ``trusted`` only after
``min_periods`` results since the last restart, while the newest result is at most
``max_result_age`` periods old and the iterate was near an eigenvector (relative residual
|L x - lambda2 x| / (lambda2 |x|) below ``residual_tol``): a consistency test, not a
"every message arrived" test; and only while it is consistent with the current graph: within
Fiedler's bound n / (n - 1) min degree for the current one-hop degrees (``bounded_now``), and with
the weights drifted too little since the snapshot to have moved lambda2 by ``drift_tol``
(``settled``, by Weyl's inequality). Until then the controller must hold the robot still. A
change of team (liveliness) restarts the estimator under a new ``epoch``; robots only
combine values of the same epoch.
"""

from __future__ import annotations

import math
from collections.abc import Collection
from dataclasses import dataclass, field

import numpy as np

COLLAPSED_NORM2 = 1e-20
"""Per robot: a snapshot |x - mean x|^2 at most this (x is rescaled to O(1) each period) has collapsed."""

MAX_REUSED = 1e6
"""Cap of one robot's reused count in its snapshot terms (``Terms``)."""

MAX_RESULTS = 3
"""Results a robot sends each round (its newest ones): a few periods of slack for a lossy link."""

Terms = tuple[float, float, float, float, float, float]
"""One robot's snapshot terms: x, x^2, x (L x), (L x)^2, weighted degree, and the neighbour values it
stepped with reused from earlier rounds since its previous snapshot (lost or late messages)."""


def _drift(now: dict[int, float], snap: dict[int, float]) -> float:
    """sum_j |A_ij(now) - A_ij(snapshot)| over both rows' neighbours (0 for the same weights, at once)."""
    if snap == now:
        return 0.0
    return sum(abs(now.get(j, 0.0) - snap.get(j, 0.0)) for j in now.keys() | snap.keys())


@dataclass(frozen=True)
class PeriodResult:
    """What a complete snapshot table of one period gives; identical on every robot that has it."""

    period: int
    base_gen: int
    """Deflation generation the snapshot's x were in."""
    mean: float
    """Mean of the snapshot x (generation ``base_gen``)."""
    max_dev: float
    """max |x_i - mean| of the snapshot (0: collapsed)."""
    norm2: float
    """|x - mean|^2 of the snapshot (<= COLLAPSED_NORM2 n: collapsed, start again)."""
    lambda2: float
    residual: float
    """|L x - lambda2 x| / (lambda2 |x|) of the snapshot (inf: collapsed)."""
    top_degree: float
    """Largest weighted degree in the snapshot (sets eps)."""
    min_degree: float = math.inf
    """Smallest weighted degree in the snapshot: lambda2 <= n / (n - 1) min degree (Fiedler's bound)."""
    reused: float = 1.0
    """Neighbour values reused by the whole team in the period before the snapshot (a sum over the
    table). Only a period with none turns momentum on for the next (the same decision on every
    robot: mixed steps have no common eigenvector). 1: unknown (an older sender)."""

    @property
    def collapsed(self) -> bool:
        """The snapshot had no non-constant part left."""
        return not math.isfinite(self.residual) or self.max_dev <= 0.0


@dataclass(frozen=True)
class EstimatorVars:
    """What a robot shares each round."""

    robot_id: int
    epoch: int
    """Team membership version: only robots with the same epoch are combined."""
    round: int
    x: float
    """Iterate component (used in the power round), in deflation generation ``gen``."""
    table: dict[int, Terms]
    """Snapshot terms of every robot heard of so far in period ``table_period``."""
    row: dict[int, float] | None = None
    """The sender's own A_ji by neighbour j: receivers use (A_ij + A_ji) / 2, so both ends of an
    edge step with the same weight even when their own values differ (stale gamma, timing).
    None: not sent; the receiver uses its own A_ij."""
    gen: int = -1
    """Period of the last result whose deflation ``x`` includes (-1: none since the restart)."""
    table_period: int = -1
    """Period whose snapshots ``table`` holds (-1: none)."""
    table_gen: int = -1
    """Deflation generation of the table's snapshots."""
    results: tuple[PeriodResult, ...] = ()
    """The sender's newest period results (at most ``MAX_RESULTS``)."""
    degree: float = -1.0
    """The sender's weighted degree (symmetrised weights) in its last round (-1: none yet): with the
    receiver's own it bounds lambda2 of the current graph (``FiedlerEstimator.trusted``)."""
    drifts: tuple[tuple[int, float], ...] = ()
    """(period, drift) for the sender's recent snapshots: the largest sum_j |A_kj(now) - A_kj(snapshot)|
    it knows of over the robots k heard so far (flooded a hop a round; ``FiedlerEstimator.settled``)."""


def make_vars(robot_id: int, epoch: int, round_index: int, x: float, table: dict[int, Terms],
              row: dict[int, float] | None, gen: int, table_period: int, table_gen: int,
              results: tuple[PeriodResult, ...], degree: float, drifts: tuple[tuple[int, float], ...]) -> EstimatorVars:
    """``EstimatorVars`` of every field, equal to the constructor's and at a third of its cost.

    The frozen dataclass's ``__init__`` sets the 12 fields one ``object.__setattr__`` at a time
    (measured: 1.9 us against 0.7 us here), and variables are built for every round sent and
    for every one decoded (49 a tick with 6 neighbours). ``test_make_vars_is_the_constructor``
    keeps the field list in step with the class.
    """
    out = object.__new__(EstimatorVars)
    out.__dict__.update(robot_id=robot_id, epoch=epoch, round=round_index, x=x, table=table, row=row, gen=gen,
                        table_period=table_period, table_gen=table_gen, results=results, degree=degree,
                        drifts=drifts)
    return out


@dataclass(frozen=True)
class EstimatorParams:
    """Tuning of the estimator."""

    eps_scale: float = 0.499
    """eps = eps_scale / (max weighted degree). Below 0.5: at 0.5 a pair of robots (lambda2 = 2 A_01 =
    2 x degree) has eps lambda2 = 1, P annihilates v2 in one step and the estimate froze at its first
    value (measured: a 2-robot team kept lambda2 = 1.977 while the true value moved)."""
    min_periods: int = 3
    """Results after a restart before the estimate may be trusted."""
    residual_tol: float = 0.1
    """Trusted while |L x - lambda2 x| <= residual_tol lambda2 |x| (x near an eigenvector)."""
    reuse_rounds: int = 4
    """A neighbour's variables stand in for missing ones for at most this many rounds."""
    max_result_age: int = 2
    """Trusted only while the newest result is from at most this many periods before the current one."""
    max_step: float = 0.25
    """eps lambda2 is kept at most this (eps from the previous result), so x changes slowly per round."""
    momentum_kappa: float = 1.5
    """Momentum (0: off). Each round x <- (1 + beta) P x - beta x_prev: a mode of P of eigenvalue mu
    grows as the larger root of r^2 - (1 + beta) mu r + beta = 0, so constants are kept (r = 1) and
    every mode below the threshold mu_beta = 2 sqrt(beta) / (1 + beta) decays at sqrt(beta), while
    those above keep real roots that separate faster than mu does (Chebyshev-like). beta puts the
    threshold at 1 - kappa eps lambda2_est: the estimate is a Rayleigh quotient, never below the
    true lambda2, so v2 stays above the threshold for any kappa > 1 (at kappa = 1 a converged
    estimate would put it on the threshold, with no separation left). Fixed random graphs, rounds
    to 1 %, median of 5: 8 robots 64 -> 40, 16 robots 144 -> 80."""
    momentum_max: float = 0.6
    """Largest beta. High modes decay at sqrt(beta) a round instead of at once, and the residual test
    weighs them by lambda_k / lambda2: uncapped (beta up to 0.95 at lambda2 ~ 0.005) the estimate came
    out right but its residual never passed (8 robots in motion, in process: trusted on 0 % of
    robot-ticks; 0.3 cap: 44.5 %, 0.6: 46.0 %, 0.8: 11.0 %; no momentum: 5.0 %)."""
    drift_tol: float = 0.1
    """Trusted only while 2 max_k sum_j |A_kj - A_kj(snapshot)| <= drift_tol lambda2: by Weyl's inequality
    that bounds how far lambda2 has moved since the snapshot its result came from."""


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
    """Relative eigen-residual of the newest result."""
    complete: bool = False
    """This robot's own table of the last period had every robot's terms."""
    gen: int = -1
    """Period of the last result applied to ``x`` (its deflation generation)."""
    reused: int = 0
    """Neighbour values taken from an earlier round (their variables for the round were missing)."""
    resyncs: int = 0
    """Times the iterate could not follow the team's deflations and started again from a random x."""
    clamped: int = 0
    """Rounds whose step was cut to 1 / (own weighted degree): the degree had outgrown eps."""
    _x_prev: float = 0.0
    """The iterate one round before (momentum)."""
    _beta: float = 0.0
    """Momentum from the last result applied (``EstimatorParams.momentum_kappa``)."""
    _reused_at_snap: int = -1
    """``reused`` at the own last snapshot (-1: none since the restart)."""
    _snap_stale: float = 0.0
    """The own last snapshot's reused term."""
    _v2: float = 0.0
    _v2_ok: bool = False
    _v2_all: dict[int, float] = field(default_factory=dict)
    _eps: float = 0.0
    _table: dict[int, Terms] = field(default_factory=dict)
    _table_period: int = -1
    """Period index (round // period) the table belongs to."""
    _snap_on_time: bool = False
    """The table's own snapshot was taken at the period's first round (not late)."""
    _snap_gen: int = -1
    _snap_raw: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Own snapshot x, (L x)_i and weighted degree (generation ``_snap_gen``)."""
    _snaps: dict[int, tuple[int, float, dict[int, Terms]]] = field(default_factory=dict)
    """Own recent tables by period: (generation, own snapshot x or nan if late, table)."""
    _steps: int = 0
    _row: dict[int, float] | None = None
    _heard: dict[int, EstimatorVars] = field(default_factory=dict)
    """Each neighbour's newest variables of this epoch."""
    _results: dict[int, PeriodResult] = field(default_factory=dict)
    """Newest results known, by period (own and flooded)."""
    _est_period: int = -1
    _bounded: bool = False
    """The newest result's lambda2 is within Fiedler's bound n / (n - 1) min degree."""
    """Period of the result the current lambda2 comes from."""
    _affine: dict[int, tuple[int, float, float] | None] = field(default_factory=dict)
    """Deflations applied, by generation: (previous generation, offset, scale); None: a random restart."""
    _degree_now: float = -1.0
    """Own weighted degree (symmetrised) in the last round (-1: no round yet)."""
    _least_degree_now: float = math.inf
    """Least weighted degree of this robot and the neighbours it stepped with in the last round."""
    _w_now: dict[int, float] = field(default_factory=dict)
    """The symmetrised weights of the last round, by neighbour."""
    _snap_w: dict[int, dict[int, float]] = field(default_factory=dict)
    """Own symmetrised weights at each recent period's snapshot."""
    _drifts: dict[int, float] = field(default_factory=dict)
    """Team drift known since each recent period's snapshot (own and flooded), by period."""
    _own_drift: tuple[dict[int, float], dict[int, dict[int, float]], dict[int, float]] = (
        field(default_factory=lambda: ({}, {}, {})))
    """(weights, the snapshot weights by period (the same dicts), own drift by period) of the last sums."""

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
        self._x_prev = self.x
        self._beta = 0.0
        self._reused_at_snap = -1
        self._snap_stale = 1.0
        self.gen = -1
        self._v2 = 0.0
        self._v2_ok = False
        self._v2_all = {}
        self._eps = self.params.eps_scale / max(team_size - 1, 1)
        self._table = {}
        self._table_period = -1
        self._snap_on_time = False
        self._snap_gen = -1
        self._snaps = {}
        self.lambda2 = 0.0
        self.residual = math.inf
        self.complete = False
        self._steps = 0
        self._heard = {}
        self._results = {}
        self._est_period = -1
        self._bounded = False
        self._affine = {}
        self._degree_now = -1.0
        self._least_degree_now = math.inf
        self._w_now = {}
        self._snap_w = {}
        self._drifts = {}
        self._own_drift = ({}, {}, {})

    def vars(self) -> EstimatorVars:
        """The variables to send to the neighbours for the current round."""
        newest = tuple(self._results[p] for p in sorted(self._results)[-MAX_RESULTS:])
        return make_vars(self.robot_id, self.epoch, self.round, self.x, dict(self._table),
                         None if self._row is None else dict(self._row), self.gen, self._table_period,
                         self._snap_gen, newest, self._degree_now, tuple(sorted(self._drifts.items())))

    def set_row(self, weights: dict[int, float]) -> None:
        """This robot's A_ij by neighbour, sent with the next variables (for symmetric weights)."""
        self._row = {int(j): float(w) for j, w in weights.items()}

    def update(self, weights: dict[int, float], neighbours: dict[int, EstimatorVars],
               reusable: Collection[int] | None = None) -> None:
        """Advance one round from the neighbours' variables.

        ``weights`` maps neighbour id to A_ij (missing = 0). ``neighbours`` holds the variables
        received (normally for this round; others of the same epoch are remembered). A
        neighbour in ``reusable`` (default: the keys of ``weights``) whose variables for this
        round are missing is stepped with its newest ones, if at most ``reuse_rounds`` old.
        The caller may jump ``round`` forward (a robot that skipped control ticks); a period
        whose start this robot missed is flooded but not used, and the next period starts clean.
        """
        for j, v in neighbours.items():
            if j == self.robot_id or v.robot_id != j or v.epoch != self.epoch or v.round > self.round:
                continue
            held = self._heard.get(j)
            if held is None:
                # In id order, not order of arrival: the round's sum over the neighbours is then the
                # same to the bit in every run (robot processes hear each other in varying order).
                self._heard[j] = v
                self._heard = dict(sorted(self._heard.items()))
            elif held.round <= v.round:
                self._heard[j] = v
            for res in v.results:
                # (_learn's own first test, inline: most flooded results are known already.)
                if res.period not in self._results and res.period > self.gen:
                    self._learn(res)
        period_index = self.round // self.period
        phase = self.round % self.period
        self._apply_due(period_index)
        allowed = set(weights) if reusable is None else set(reusable)
        peers: list[tuple[EstimatorVars, float]] = []
        for j, v in self._heard.items():
            if v.round != self.round:
                if j not in allowed or self.round - v.round > self.params.reuse_rounds:
                    continue
                self.reused += 1
            xj = v.x if v.gen == self.gen else self._carry(v.x, v.gen)
            if xj is not None:
                peers.append((v, xj))
        # Symmetric weights: the mean of both ends' values (a neighbour silent this round: our half).
        w = {
            v.robot_id: float(weights.get(v.robot_id, 0.0)) if v.row is None
            else 0.5 * (float(weights.get(v.robot_id, 0.0)) + float(v.row.get(self.robot_id, 0.0)))
            for v, _ in peers
        }
        lx = sum(w[v.robot_id] * (self.x - xj) for v, xj in peers)
        if phase == 0 or period_index != self._table_period:
            degree = sum(w.values())
            self._table_period = period_index
            self._snap_on_time = phase == 0
            self._snap_gen = self.gen
            self._snap_raw = (self.x, lx, degree)
            # Reuse since the previous snapshot; none before the first one: unknown (counts as 1).
            stale = float(min(self.reused - self._reused_at_snap, MAX_REUSED)) if self._reused_at_snap >= 0 else 1.0
            self._reused_at_snap = self.reused
            self._snap_stale = stale
            # A late snapshot is from a later power step than the others': keep it out of
            # every table (they come out incomplete, so nobody uses this period), but still
            # forward the others' terms.
            own = {self.robot_id: (self.x, self.x * self.x, self.x * lx, lx * lx, degree, stale)}
            self._table = own if self._snap_on_time else {}
            self._snaps[period_index] = (self.gen, self.x if self._snap_on_time else math.nan, self._table)
            self._snap_w[period_index] = w
            for old in [p for p in self._snaps if p < period_index - 2]:
                del self._snaps[old]
            for old in [p for p in self._snap_w if p < period_index - 2]:
                del self._snap_w[old]
                self._drifts.pop(old, None)
        table = self._table
        for v, _ in peers:
            if v.table_period == self._table_period and v.table_gen == self._snap_gen:
                # The terms first heard of are kept (set differences: most entries are known already).
                for rid in v.table.keys() - table.keys():
                    table[rid] = v.table[rid]
        # eps comes from the last result's largest degree. A degree that has grown past 1 / eps since
        # (weak links at the snapshot, strong ones now) made the step unstable: x grew some 49x a round
        # and reached 1e150 (measured: the free controller's office exploration, whose robots spread
        # until lambda2 ~ 1e-34 and the top degree 0.07, so eps = 7.3). With step x degree <= 1 the
        # new x_i is a convex combination of x_i and its neighbours' x_j: never larger than the largest.
        degree_now = float(sum(w.values()))  # a float on the wire even with no weights (sum of none is int 0)
        self._degree_now = degree_now
        self._least_degree_now = min([degree_now, *(v.degree for v, _ in peers if v.degree >= 0.0)])
        self._w_now = w
        self._update_drift([v for v, _ in peers])
        step = self._eps if self._eps * degree_now <= 1.0 else 1.0 / degree_now
        if step < self._eps:
            self.clamped += 1
        moved = self.x - step * lx
        if self._beta > 0.0 and step == self._eps:
            # (Not on a clamped round: there the plain step keeps x within its neighbours' range.)
            moved = (1.0 + self._beta) * moved - self._beta * self._x_prev
        self._x_prev = self.x
        self.x = moved
        if phase == self.period - 1:
            self._finish_period(period_index)
        self.round += 1

    # ---- periods, results and deflation ----------------------------------------------------
    def _finish_period(self, period_index: int) -> None:
        n = self.team_size
        self.complete = self._snap_on_time and len(self._table) == n
        if not self.complete or period_index in self._results:
            return
        # In robot id order: the same sums to the last bit on every robot (a table's merge order
        # differs from robot to robot), so every robot steps with the same eps and beta.
        # Python sums, not numpy's (the same to the bit): a few dozen numbers, ~20 -> 5 us (7 robots).
        xs, x2s, xlxs, lx2s, degrees, reuses = zip(*(self._table[rid] for rid in sorted(self._table)), strict=True)
        k = len(xs)
        sum_x, sum_x2, sum_xlx, sum_lx2 = sum(xs), sum(x2s), sum(xlxs), sum(lx2s)
        mean = sum_x / k
        norm2 = sum_x2 - k * mean * mean
        top_degree, min_degree, reused = max(degrees), min(degrees), sum(reuses)
        max_dev = max(abs(x - mean) for x in xs)
        if n >= 2 and norm2 <= COLLAPSED_NORM2 * k:
            # The iterate has no non-constant part left: P = I - eps L can annihilate v2 (a pair has
            # eps lambda2 = 1), and after a partition heals each side's x may be 0. Its Rayleigh
            # quotient means nothing: untrusted, and start again from a random x.
            res = PeriodResult(period_index, self._snap_gen, mean, 0.0, 0.0, 0.0, math.inf, top_degree, min_degree,
                               reused)
        elif n >= 2 and norm2 > 0.0:
            lam = max(sum_xlx / norm2, 0.0)
            # |L x - lambda x| / (lambda |x|): how far the iterate is from an eigenvector.
            spread = max(sum_lx2 / norm2 - lam**2, 0.0)
            res = PeriodResult(period_index, self._snap_gen, mean, max_dev, norm2, lam,
                               math.sqrt(spread) / max(lam, 1e-12), top_degree, min_degree, reused)
        else:
            return
        self._learn(res)

    def _learn(self, res: PeriodResult) -> None:
        """A period's result (own or a neighbour's): the newest sets the estimate; all wait to deflate."""
        if res.period in self._results or res.period <= self.gen:
            return
        if self._results and res.period < min(self._results) and len(self._results) >= MAX_RESULTS:
            return
        self._results[res.period] = res
        for old in sorted(self._results)[:-MAX_RESULTS]:
            del self._results[old]
        if res.period > self._est_period:
            self._est_period = res.period
            self._steps += 1
            self.lambda2 = res.lambda2
            self.residual = res.residual
            n = self.team_size
            # Well above Fiedler's bound the quotient is not lambda2: the iterate has settled on
            # another mode (measured: delayed values at 20 % loss made the top mode grow with a
            # small residual). Near the bound (nearly complete graphs, lambda2 ~ lambda3) an
            # iterate within the residual tolerance may be a little above it.
            bound = n / (n - 1) * res.min_degree * (1.0 + self.params.residual_tol) if n >= 2 else 0.0
            self._bounded = res.lambda2 <= bound
            gen, snap_x, table = self._snaps.get(res.period, (-2, math.nan, {}))
            usable = gen == res.base_gen and not res.collapsed
            self._v2_ok = usable and math.isfinite(snap_x)
            if usable:
                scale = 1.0 / math.sqrt(res.norm2)
                self._v2 = (snap_x - res.mean) * scale if self._v2_ok else 0.0
                self._v2_all = {rid: (t[0] - res.mean) * scale for rid, t in table.items()}
            else:
                self._v2_all = {}
        if res.collapsed:
            # Start again at once (a random x is not a function of the old one: no ordering needed).
            self._restart_iterate(res.period)

    def _apply_due(self, period_index: int) -> None:
        """Deflate by every known result of a past period not applied yet, oldest first."""
        for p in sorted(self._results):
            if p > period_index - 1 or p <= self.gen:
                continue
            res = self._results[p]
            offset = self._carry(res.mean, res.base_gen)
            scale_to_now = self._scale_since(res.base_gen)
            if offset is None or scale_to_now is None:
                # A deflation between its generation and ours is unknown here: follow the team from a
                # random x (the residual test keeps the estimate untrusted until it converges again).
                self.resyncs += 1
                self._restart_iterate(p)
                continue
            dev = res.max_dev * scale_to_now
            shift = math.floor(math.log2(dev)) if dev > 0.0 else 0
            scale = math.ldexp(1.0, -shift)
            self.x = (self.x - offset) * scale
            self._x_prev = (self._x_prev - offset) * scale
            self._affine[p] = (self.gen, offset, scale)
            self.gen = p
            if res.top_degree > 1e-9:
                # (A period with no edges at all, as before the first neighbour states,
                # keeps the old step: eps ~ 1 / 0 would blow the iterate up.)
                self._eps = self.params.eps_scale / res.top_degree
                if res.lambda2 > 0.0 and not res.collapsed:
                    # Keep rho = 1 - eps lambda2 >= 1 - max_step: a value reused from an earlier
                    # round is then close to the current one (measured: a still 4-robot team with
                    # all-pairs links, rho = 0.33, stepped with values 3-80x too large at 20 % loss).
                    self._eps = min(self._eps, self.params.max_step / res.lambda2)
                self._beta = self._momentum(res.lambda2 if not res.collapsed and res.reused == 0.0 else 0.0)
        for old in [g for g in self._affine if g < self.gen - 4 * MAX_RESULTS]:
            del self._affine[old]
        if self._table_period == period_index and self._snap_on_time and self._snap_gen != self.gen:
            # Deflated after this period's snapshot: the own terms in the new generation, flooded
            # afresh (the old generation's table would never meet the others').
            x, lx, degree = self._snap_raw
            carried, factor = self._carry(x, self._snap_gen), self._scale_since(self._snap_gen)
            snap_x = math.nan
            if carried is None or factor is None:
                self._snap_on_time = False
                self._table = {}
            else:
                snap_x, lx = carried, lx * factor
                self._table = {self.robot_id: (snap_x, snap_x * snap_x, snap_x * lx, lx * lx, degree,
                                               self._snap_stale)}
                self._snap_raw = (snap_x, lx, degree)
            self._snap_gen = self.gen
            self._snaps[period_index] = (self.gen, snap_x, self._table)

    def _update_drift(self, peers: list[EstimatorVars]) -> None:
        """Own drift of the weights since each recent snapshot, maxed with the neighbours' (flooded).

        Within a tick of the sync exchange the weights are the same in every round, and most
        neighbours forward the same drifts: the own sums are remembered while the weights and
        the snapshots stay the same, and each distinct drifts tuple is read once.
        """
        now = self._w_now
        heard: dict[int, float] = {}
        for drifts in {v.drifts for v in peers}:
            for p, d in drifts:
                if d > heard.get(p, -1.0):
                    heard[p] = d
        memo_now, memo_snaps, own = self._own_drift
        snaps = self._snap_w
        if (memo_now != now or memo_snaps.keys() != snaps.keys()
                or any(memo_snaps[p] is not snap for p, snap in snaps.items())):
            own = {p: _drift(now, snap) for p, snap in snaps.items()}
            self._own_drift = (now, dict(snaps), own)
        self._drifts = {p: max(d, heard.get(p, 0.0)) for p, d in own.items()}

    def _momentum(self, lambda2: float) -> float:
        """The momentum beta for a result's lambda2 at the current eps (``EstimatorParams.momentum_kappa``); 0: none."""
        kappa = self.params.momentum_kappa
        mu = 1.0 - kappa * self._eps * lambda2
        if kappa <= 0.0 or lambda2 <= 0.0 or not 0.0 < mu < 1.0:
            return 0.0
        return min(((1.0 - math.sqrt(1.0 - mu * mu)) / mu) ** 2, self.params.momentum_max)

    def _restart_iterate(self, period: int) -> None:
        self.x = float(self.rng.normal())
        self._x_prev = self.x
        self._affine[period] = None
        self.gen = period

    def _chain(self, gen: int) -> list[tuple[float, float]] | None:
        """The deflations (offset, scale) from generation ``gen`` to ours, oldest first; None if unknown."""
        steps: list[tuple[float, float]] = []
        g = self.gen
        while g != gen:
            if g < gen or g not in self._affine:
                return None
            link = self._affine[g]
            if link is None:
                return None
            prev, offset, scale = link
            steps.append((offset, scale))
            g = prev
        steps.reverse()
        return steps

    def _carry(self, value: float, gen: int) -> float | None:
        """A value of generation ``gen`` in this robot's generation (None: not reachable)."""
        steps = self._chain(gen)
        if steps is None:
            return None
        for offset, scale in steps:
            value = (value - offset) * scale
        return value

    def _scale_since(self, gen: int) -> float | None:
        steps = self._chain(gen)
        return None if steps is None else math.prod(s for _, s in steps)

    @property
    def v2(self) -> float:
        """This robot's component of the unit-norm v2 estimate."""
        return self._v2

    def v2_of(self, robot_id: int) -> float | None:
        """Robot ``robot_id``'s component of the same unit-norm v2 estimate (None if unheard)."""
        return self._v2_all.get(robot_id)

    @property
    def trusted(self) -> bool:
        """Enough results since the last restart, the newest recent, and the iterate near an eigenvector.

        The residual test, not a "lambda2 stopped changing" test: in motion lambda2 moves
        by design, and a converged iterate tracks it. Nor an "every message arrived" test:
        a result flooded from a neighbour is the same result.
        """
        if self.team_size < 2 or not self._v2_ok or not self._bounded or self._steps < self.params.min_periods:
            return False
        current = max(self.round - 1, 0) // self.period
        if current - self._est_period > self.params.max_result_age:
            return False
        if not self.bounded_now or not self.settled:
            return False
        return self.residual <= self.params.residual_tol

    @property
    def settled(self) -> bool:
        """The weights have moved too little since the result's snapshot to have moved lambda2 much.

        Weyl's inequality: |lambda2(L) - lambda2(L')| <= |L - L'|_2 <= 2 max_k sum_j |A_kj - A'_kj|
        (Gershgorin on the difference). The max is over the robots heard of so far, itself
        included, flooded a hop a round from the snapshot on (so the team's drift has reached every
        robot by the time the period's result has); a robot with no snapshot of that period does
        not trust the result.
        """
        if self.team_size < 2:
            return True
        drift = self._drifts.get(self._est_period)
        return drift is not None and 2.0 * drift <= self.params.drift_tol * self.lambda2

    @property
    def bounded_now(self) -> bool:
        """The estimate is within Fiedler's bound n / (n - 1) min degree for the current degrees.

        Of this robot and the neighbours it stepped with in the last round (their degree rides
        on their variables): a result is a period or two old, and a graph that weakened since
        (a robot's edges fading round a corner) can have a lambda2 an order of magnitude below
        it. The bound holds for every degree, so a single robot's view can refute the estimate.
        Measured in the 8-robot office demo, pipelined, in process: trusted estimates 15.3x off
        at p95 without this test, 0.16 with a bound of the same kind.
        """
        n = self.team_size
        if n < 2 or not math.isfinite(self._least_degree_now):
            return True
        return self.lambda2 <= n / (n - 1) * self._least_degree_now * (1.0 + self.params.residual_tol)
