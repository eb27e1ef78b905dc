"""Which wheel of a pair just rolled over a bump, and by how much it over-counted.

Given a trusted heading change of the vehicle from elsewhere (the hitch kinematics), the pair's
wheel-difference residual raw = (dR - dL) - b*dtheta is what the wheels add that the motion does not
explain. It has two parts:

- systematic: unequal wheel diameters give raw = alpha*ds, a wrong wheelbase raw = beta*b*dtheta.
  Both are learned online (UMBmark's E_d and E_b) by exponentially weighted least squares over the
  last `memory_m` of wheel travel. The regressors are ds and the wheels' own difference dR - dL, not
  b*dtheta: raw = alpha/(1+beta) ds + beta/(1+beta) (dR - dL) exactly, and the hitch encoder's noise,
  which is in dtheta, is then only in raw. A regressor with noise in it biases its coefficient towards
  -1 (raw holds the same noise with the opposite sign): a parked robot with a noisy encoder learned
  beta -0.24 in ten minutes that way. The samples are summed into blocks of BLOCK_M of wheel travel
  and turn (a parked robot closes none); each block's residual is clipped (Huber); blocks wait two blocks
  before they count, and the waiting ones are dropped when a bump episode opens, so the start of a
  bump, seen only once it has grown, stays out of the calibration;
- a bump: one wheel over-counts by dD = 2(sqrt(2Rh) - sqrt(2Rh - h^2)) over 2*sqrt(2Rh - h^2) of
  travel, a burst of residual of one sign. A leaky sum of the calibrated residual (forgetting over
  `window_m` of travel) above a threshold (`threshold_m`, raised above a noisy hitch encoder's own
  residual, and by what a wheelbase error not learned yet could explain in the turn just driven)
  opens an episode of MAX_EPISODE_M of travel. The over-counting wheel is the one whose
  excess has the sign of its own motion, so the centre's distance was over-counted by half the
  episode's residual, whichever wheel it was: `update` returns the part of that correction due at
  this sample (the paper's composite translational correction, section 3.4, with the wheel found).
  Wheels turning in opposite senses make the wheel ambiguous: no episode opens then.
"""

from __future__ import annotations

import math
from collections import deque

PRIOR_M2 = 1e-4  # weight of the zero-error prior: that of one block of 1 cm (m^2)
BLOCK_M = 0.05  # calibration block length, wheel travel (m)
PENDING_BLOCKS = 2  # blocks that wait before they calibrate
CLIP_COUNTS = 4.0  # a block's residual is clipped this many counts (plus an encoder step) from the model
MAX_EPISODE_M = 0.12  # a 15 mm bump under a 75 mm wheel spans 2*sqrt(2Rh - h^2) = 90 mm of travel
NOISE_SIGMAS = 4.0  # the threshold stays above this many RMS of one sample's residual
NOISE_GAIN = 0.005  # that RMS is averaged over about 200 samples
BETA_SIGMA = 0.02  # prior uncertainty of the wheelbase ratio E_b (2 %), shrinking as turns teach it
BACK_TO_BACK_M = 0.12  # an episode opening this soon after the previous one is suspect ...
SUSPECT_STREAK = 3  # ... and after this many in a row the calibration is off: it learns through them, corrects nothing
MAX_Q = 0.5  # beta at most 1 (a wheelbase twice the nominal): q -> 1 is wheels that turn while the joint says not


class BumpDetector:
    __slots__ = ("_b", "_threshold_m", "_window_m", "_memory_m", "_clip_m", "alpha", "beta", "_p", "_q", "_s11", "_s12",
                 "_s22", "_s1e", "_s2e", "_acc", "_in_episode", "_episode_sum", "_applied", "_owner", "_episode_m",
                 "_blk_ds", "_blk_wd", "_blk_raw", "_blk_m", "_pending", "_gap_m", "_streak", "_noise_m2", "_acc_turn",
                 "episodes")

    def __init__(self, wheelbase_m: float, m_per_tick: float, joint_lsb_rad: float, threshold_m: float = 4e-4,
                 window_m: float = 0.1, memory_m: float = 3.0) -> None:
        self._b = wheelbase_m
        self._threshold_m = threshold_m
        self._window_m = window_m
        self._memory_m = memory_m
        self._clip_m = CLIP_COUNTS * m_per_tick + wheelbase_m * joint_lsb_rad
        self.alpha = self.beta = 0.0
        self._p = self._q = 0.0  # the regression's own coefficients (see _calibrate)
        self._s11 = self._s22 = self._s12 = self._s1e = self._s2e = 0.0
        self._acc = 0.0  # leaky sum of the calibrated residual
        self._acc_turn = 0.0  # leaky sum of the turn |dR - dL| over the same travel
        self._in_episode = False
        self._episode_sum = self._applied = self._owner = self._episode_m = 0.0
        self._blk_ds = self._blk_wd = self._blk_raw = self._blk_m = 0.0
        self._pending: deque[tuple[float, float, float]] = deque()
        self._gap_m = math.inf  # travel since the last episode closed
        self._streak = 0  # episodes in a row that opened right after the previous one
        self._noise_m2 = 0.0  # mean square of one sample's calibrated residual outside episodes
        self.episodes = 0

    def update(self, dl: float, dr: float, dtheta: float) -> float:
        """Feed one sample's wheel distances (m) and the trusted heading change (rad); returns the
        correction (m) to add to the centre's distance (dl + dr)/2 at this sample."""
        ds = 0.5 * (dl + dr)
        bth = self._b * dtheta
        wd = dr - dl
        raw = wd - bth
        e = raw - self.alpha * ds - self.beta * bth
        travel = 0.5 * (abs(dl) + abs(dr))
        keep = 1.0 - travel / self._window_m
        if keep < 0.0:
            keep = 0.0
        self._acc = self._acc * keep + e
        self._acc_turn = self._acc_turn * keep + abs(wd)
        if self._in_episode:
            if self._streak >= SUSPECT_STREAK:
                self._block(ds, wd, raw, travel)
            self._episode_sum += e
            self._episode_m += travel
            if self._episode_m > MAX_EPISODE_M:
                self._in_episode = False  # the bump is over and explained: the next one starts afresh
                self._acc = 0.0
                self._gap_m = 0.0
                return 0.0
            due = abs(self._episode_sum) - self._applied
            self._applied += due
            if self._streak >= SUSPECT_STREAK:
                return 0.0  # the calibration is off, not a bump: the centre over-counted nothing
            return -0.5 * self._owner * due
        self._gap_m += travel
        self._noise_m2 += NOISE_GAIN * (min(e * e, self._threshold_m ** 2) - self._noise_m2)
        threshold = max(self._threshold_m, NOISE_SIGMAS * math.sqrt(self._noise_m2))
        # a wheelbase error not learned yet looks like a bump in a turn: allow for what is not known
        threshold += BETA_SIGMA * self._acc_turn * math.sqrt(PRIOR_M2 / (self._s22 + PRIOR_M2))
        if abs(self._acc) > threshold and dl * dr >= 0.0 and ds != 0.0:
            self._in_episode = True
            self.episodes += 1
            self._episode_sum, self._applied = self._acc, abs(self._acc)
            self._episode_m = 0.0
            self._streak = self._streak + 1 if self._gap_m < BACK_TO_BACK_M else 0
            if self._streak < SUSPECT_STREAK:
                self._pending.clear()
                self._blk_ds = self._blk_wd = self._blk_raw = self._blk_m = 0.0
            # the bumped wheel's excess is in its direction of motion, so the centre over-counted by half
            # of it whichever wheel it was (forward: right if the residual is positive, else left)
            self._owner = math.copysign(1.0, ds)
            if self._streak >= SUSPECT_STREAK:
                return 0.0
            return -0.5 * self._owner * self._applied
        self._block(ds, wd, raw, travel)
        return 0.0

    def _block(self, ds: float, wd: float, raw: float, travel: float) -> None:
        """Sum the sample into the open block; a block closes after BLOCK_M of wheel travel and turn, none
        while the wheels stand still (the turn b*dtheta of a parked robot is the hitch encoder's noise)."""
        self._blk_ds += ds
        self._blk_wd += wd
        self._blk_raw += raw
        if travel:
            self._blk_m += travel + abs(wd - raw)  # wd - raw: the kinematic turn b*dtheta
        if self._blk_m < BLOCK_M:
            return
        pending = self._pending
        pending.append((self._blk_ds, self._blk_wd, self._blk_raw))
        self._blk_ds = self._blk_wd = self._blk_raw = self._blk_m = 0.0
        if len(pending) > PENDING_BLOCKS:
            self._calibrate(*pending.popleft())

    def _calibrate(self, ds: float, wd: float, raw: float) -> None:
        """One step of exponentially weighted least squares for raw = p*ds + q*(dR - dL) over a block, its
        residual clipped around the current model (Huber) so that a missed bump moves it little; then
        alpha = p/(1 - q), beta = q/(1 - q) (from dR - dL = (1 + beta) b dtheta + alpha ds)."""
        clip = self._clip_m
        p, q = self._p, self._q
        model = p * ds + q * wd
        y = raw if abs(raw - model) <= clip else model + math.copysign(clip, raw - model)
        forget = 1.0 - (abs(ds) + abs(wd)) / self._memory_m
        if forget < 0.5:
            forget = 0.5
        s11 = self._s11 = self._s11 * forget + ds * ds
        s12 = self._s12 = self._s12 * forget + ds * wd
        s22 = self._s22 = self._s22 * forget + wd * wd
        s1e = self._s1e = self._s1e * forget + ds * y
        s2e = self._s2e = self._s2e * forget + wd * y
        s11 += PRIOR_M2  # a weak prior at zero error keeps a direction never seen at zero
        s22 += PRIOR_M2
        det = s11 * s22 - s12 * s12
        p = self._p = (s22 * s1e - s12 * s2e) / det
        q = self._q = min((s11 * s2e - s12 * s1e) / det, MAX_Q)
        self.alpha = p / (1.0 - q)
        self.beta = q / (1.0 - q)
