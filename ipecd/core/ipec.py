"""`ipec` (the default): the trailer's heading from its kinematics, the robot's from the hitch angle.

Because the hitch encoder is absolute, theta_robot = theta_trailer + phi holds at every sample, so
only ONE heading has to be integrated, and it can be the one with the best increment. The measured
winner (docs/estimator.md) is the trailer heading from the no-side-slip kinematics of the towed link,
driven by the robot's distance ds and the hitch angle, with no wheel difference at all:

    dtheta_t = (ds * sin(phi) - d * cos(phi) * dphi) / (L + d * cos(phi))     (phi at mid-sample)
    theta_r  = theta_t + phi

A bump or a wrong wheel diameter under any wheel changes no wheel *difference* that is used, so the
heading takes no jump; the quantisation of phi never accumulates (it is absolute, and its step enters
dtheta_t through dphi, which telescopes). What remains is the robot's distance ds: a bump makes one
robot wheel over-count, ds by half of that. `BumpDetector` compares the robot's wheel difference with
the heading change above, learns the robot's systematic errors (E_d, E_b) online, finds the bursts a
bump leaves, and gives back the over-count (the composite translational correction, with the wheel
identified); the learned E_d also rescales the two wheels' distances.

Without a hitch angle (joint frame lost, sensor fault, implausible jump) the robot carries its heading
on its own wheels, corrected by the learned E_d and E_b; a gap shorter than BRIDGE_M of travel is then
bridged by the kinematics over the whole gap (phi is absolute), after a longer one the trailer is
re-placed behind the robot (no jump of the robot). A lost robot frame defers the sample: the next one's
deltas cover it. Robot wheels not trusted this sample: the centre's distance comes from the good
wheel (calibrated by the learned E_d and E_b) and the kinematic heading, or from the trailer's wheels
if both robot wheels are out.

The covariance is a simple propagated model (robot x, y, theta): heading random walk per metre from
the hitch encoder's half-step bias seen over L + d, along-track random walk from bumps too small to
detect, plus the encoder's quantisation on theta. It ranks situations (joint lost: it grows fast); it
is not a calibrated 1-sigma.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from ipecd.core.base import EstimatorBase
from ipecd.core.bump_detector import BumpDetector
from ipecd.core.geometry import wrap_angle
from ipecd.core.odometry import integrate_arc
from ipecd.core.types import Estimate, Pose2D, Sample

if TYPE_CHECKING:  # only annotations: the core imports no I/O (ipecd.config reads YAML)
    from ipecd.config import Config

_new = tuple.__new__  # a Pose2D per sample, without the NamedTuple constructor's Python frame

BRIDGE_M = 0.1  # a hitch-angle gap shorter than this (wheel travel) is bridged by the kinematics ...
BRIDGE_RAD = 0.2  # ... if the robot turned less than this in it: one mid-gap phi holds only over a small swing
ALONG_TRACK_M2_PER_M = (1e-3) ** 2  # undetected small bumps: ~1 mm of distance per metre, random walk
ODOMETRY_HEADING_RAD2_PER_M = (0.01) ** 2  # heading on robot wheels alone (joint lost), per metre
_PI = math.pi
MIN_LEVERAGE = 0.2  # a distance solved from a wheel whose motion depends on ds less than this: not used
OBSERVE_COUNTS = 500  # of the trailer's wheel: the hitch's travel a window observes, far beyond quantisation ...
MIN_ROOT_SLOPE = 0.1  # ... and where its quadratic's root is not too near the other (see _one_wheel_and_trailer)
MAX_OBSERVED_JUMP_RAD = 0.14  # 8 deg: an observed hitch angle further than this from the carried one is not used
PHI_PULL = 0.2  # an observed hitch angle pulls the carried one this much a window (it is noisy: a window's counts)
MAX_WINDOW_DEFERRALS = 3  # samples in a row without the trailer's frame deferred in an observation's window
MIN_LINK_LEVER = 0.2  # of L: a link lever L + d cos(phi) below this is singular kinematics (d > L, jackknifed)


class _Window:
    """The observation's window (hitch angle and one robot wheel lost; `Ipec._window`)."""

    __slots__ = ("phi_t", "k", "start_phi", "sum_w", "sum_v", "sum_lat", "used_ds", "used_dthr", "paired",
                 "deferred")

    def __init__(self, phi_t: float, k: float, start_phi: float) -> None:
        self.phi_t = phi_t  # the time of the last accepted hitch angle when it opened
        self.k = k  # the good wheel's lever: negative for the left wheel
        self.start_phi = start_phi  # the carried hitch angle at its start
        self.sum_w = self.sum_v = self.sum_lat = 0.0  # the sums of w, v_t and L dtheta_t
        self.used_ds = self.used_dthr = 0.0  # the distance and turn integrated through it
        self.paired = True  # every sample's linear pair solved
        self.deferred = 0  # samples without the trailer's frame deferred in a row since the last added


class Ipec(EstimatorBase):
    method = "ipec"

    def __init__(self, cfg: Config, start: Pose2D = Pose2D(0.0, 0.0, 0.0)) -> None:
        super().__init__(cfg)
        self._x, self._y, self._thr = start
        self._tht = self._thr
        self._phi_prev: float | None = None  # hitch angle of the last sample the kinematics used
        self._phi_out = 0.0  # latest hitch angle, to place the trailer
        self._bumps = BumpDetector(self._b_r, self._robot_odo.m_per_tick, self.joint_lsb_rad)
        lsb = self.joint_lsb_rad
        self._q_heading = (0.5 * lsb / (self._L + self._d)) ** 2  # rad^2 per metre
        self._r_heading = lsb * lsb / 12.0  # the absolute encoder's own quantisation, rad^2
        self._p = [0.0] * 6  # xx, xy, yy, xt, yt, tt
        # since the hitch angle was lost: the robot's distance (signed), its wheels' travel and its turn
        self._gap_ds = self._gap_m = self._gap_rad = 0.0
        self._observe_m = OBSERVE_COUNTS * self._trailer_odo.m_per_tick
        self._win: _Window | None = None  # the observation's window; None: none open

    @property
    def learned_systematic(self) -> tuple[float, float]:
        """(alpha, beta): the robot's learned wheel-difference errors, (dR - dL) - b*dtheta = alpha*ds +
        beta*b*dtheta (unequal diameters, wheelbase error)."""
        return self._bumps.alpha, self._bumps.beta

    def set_pose(self, pose: Pose2D) -> None:
        """Also ends a hitch-angle gap in progress: bridged afterwards, it would add the turn driven before
        the new pose to a trailer heading rebuilt from it. The next hitch angle re-places the trailer."""
        self._x, self._y, self._thr = pose
        self._tht = self._thr - self._phi_out
        self._p = [0.0] * 6
        self._phi_prev = None
        self._gap_ds = self._gap_m = self._gap_rad = 0.0
        self._win = None

    def step(self, sample: Sample) -> Estimate:
        t = self._clock(sample)
        phi = self._joint(sample.joint, t)
        if sample.robot is None:
            self._defer(sample, t)
            return self._output(sample, phi)
        if sample.trailer is None:
            win = self._win
            if phi is None and win is not None and win.deferred < MAX_WINDOW_DEFERRALS:
                # the observation's window open: its sums need both vehicles' deltas over the same samples, so
                # the sample is deferred, as without the robot's reading (the next deltas cover it), where
                # the trailer's rebaseline below would end the window (review AA: at 1 kHz a window is ~100
                # samples, and with 5 % of the trailer's frames lost it never closed); a few in a row only,
                # or a trailer node gone would hold the robot where it was
                win.deferred += 1
                self.stats.deferred_samples += 1
                self._robot_odo.hold(sample.robot, t)
                return self._output(sample, None)  # phi is None here (mypyc refuses a variable narrowed to None)
            dl, dr = self._robot_odo.update(sample.robot, t)
            tl = tr = None
            self._trailer_odo.rebaseline()  # only the robot's deltas cover this sample
        else:
            dl, dr = self._robot_odo.update(sample.robot, t)
            tl, tr = self._trailer_odo.update(sample.trailer, t)
        alpha, beta = self._bumps.alpha, self._bumps.beta
        phi_prev = self._phi_prev
        lever = 0.0
        if phi is not None and phi_prev is not None and self._gap_m <= BRIDGE_M and self._gap_rad <= BRIDGE_RAD:
            dphi = wrap_angle(phi - phi_prev)
            pm = phi_prev + 0.5 * dphi
            c, s = math.cos(pm), math.sin(pm)
            lever = self._L + self._d * c

        if abs(lever) < MIN_LINK_LEVER * self._L:
            # no hitch angle to hold the headings together: the robot's own (calibrated) wheels carry
            # the heading; a short gap is bridged afterwards by the kinematics over the whole gap. Also
            # a link whose kinematics are singular (a hitch offset d > L, jackknifed to cos phi near -L/d:
            # the lever L + d cos phi near 0): the trailer is then placed behind the robot
            seen = None  # the hitch angle the trailer's motion shows (one robot wheel out)
            if dl is not None and dr is not None:
                ds = 0.5 * (dl + dr) + 0.25 * alpha * (dl - dr)
                dthr = ((dr - dl) - alpha * ds) / (self._b_r * (1.0 + beta))
                if self._win is not None and phi is None and tl is not None and tr is not None:
                    # the faulted wheel good again in an open window: the window goes on, the sample's turn
                    # the two wheels' (review AA: a fault bit that flickered, good one sample in five,
                    # reset every window: 111 cm after paper-square's corner exit, 0.5 cm so)
                    left = self._win.k < 0.0  # the window's good wheel
                    good = self._good_wheel(dl if left else None, None if left else dr)
                    assert good is not None  # both wheels are good here
                    ds, dthr, seen = self._window(*good, 0.5 * (tl + tr), self._L * (tr - tl) / self._b_t, ds, dthr,
                                                  True)
                else:
                    self._win = None
            elif tl is not None and tr is not None:
                ds, dthr, seen = self._one_wheel_and_trailer(dl, dr, tl, tr, phi)
            else:
                dthr, ds = 0.0, self._distance(dl, dr, None, None, 0.0, 0.0)
                self._win = None
            if phi is None:  # the hitch angle the two vehicles' turns carry on, pulled towards what the trailer shows
                carried = self._carried_phi(ds, dthr, tl, tr)
                self._phi_out = carried if seen is None else wrap_angle(carried + PHI_PULL * wrap_angle(seen - carried))
            self._x, self._y, _ = integrate_arc(self._x, self._y, self._thr, ds, dthr)
            self._thr += dthr
            travel = abs(ds) + 0.5 * self._b_r * abs(dthr)  # the wheels': a turn in place is travel too
            self._propagate(ds, travel * ODOMETRY_HEADING_RAD2_PER_M)
            if phi is None and phi_prev is not None:
                self._gap_ds += ds
                self._gap_m += travel
                self._gap_rad += abs(dthr)
            else:  # the start, or the end of a long gap: the trailer is placed behind the robot
                self._tht = self._thr - (self._phi_out if phi is None else phi)
                self._phi_prev = phi
                self._gap_ds = self._gap_m = self._gap_rad = 0.0
            return self._output(sample, phi)

        gain = s / lever
        link_turn = self._d * c * dphi / lever
        if dl is not None and dr is not None:
            ds = 0.5 * (dl + dr) + 0.25 * alpha * (dl - dr)
            if self._gap_m == 0.0:
                ds += self._bumps.update(dl, dr, ds * gain - link_turn + dphi)
                self.stats.corrections = self._bumps.episodes
        else:
            ds = self._solve_distance(dl, dr, tl, tr, 0.0 if self._gap_m > 0.0 else dphi, c, s, lever)
        if self._gap_m > 0.0:  # the end of a short gap: the kinematics over all of it, from its start
            dtht = (self._gap_ds + ds) * gain - link_turn
            self._gap_ds = self._gap_m = self._gap_rad = 0.0
        else:
            dtht = ds * gain - link_turn
        self._tht += dtht
        assert phi is not None  # the kinematics run only with a hitch angle (for mypy: it cannot see that)
        dthr = self._tht + phi - self._thr
        if dthr > _PI or dthr < -_PI:  # phi crossed its +-pi code boundary: theta_t + phi is 2 pi off theta_r
            wrapped = wrap_angle(dthr)
            self._tht += wrapped - dthr  # and stays so: shift theta_t by those 2 pi (no trigonometry changes)
            dthr = wrapped
        self._x, self._y, _ = integrate_arc(self._x, self._y, self._thr, ds, dthr)
        self._thr += dthr
        self._phi_prev = phi
        self._propagate(ds, abs(ds) * self._q_heading)
        # what each vehicle's own wheels would have said, minus what was used: the correction
        corr_r = dthr - (dr - dl) / self._b_r if dl is not None and dr is not None else 0.0
        corr_t = dtht - (tr - tl) / self._b_t if tl is not None and tr is not None else 0.0
        return self._output(sample, phi, corr_r, corr_t)

    def _one_wheel_and_trailer(self, dl: float | None, dr: float | None, tl: float, tr: float,
                               phi: float | None) -> tuple[float, float, float | None]:
        """(ds, dtheta_r, the hitch angle the trailer's motion shows or None) without a usable hitch angle,
        from one robot wheel w and the trailer's wheels, w and its lever k calibrated by the learned E_d
        and E_b (w / (1 -+ alpha/2), k = -+ b (1 + beta) / 2 for the left and the right wheel).

        Two views of the hitch's velocity. Linear: w = ds + k dtheta_r and the trailer's distance
        v_t = ds cos(phi) + d sin(phi) dtheta_r, with the last phi (carried on by the turns). Its error
        feeds back: an error e of phi becomes e (1 + L dtheta_t / (d sin phi - k cos phi)) at the next
        sample, which grows without bound in some corners (review W: 471 cm after 2 s). Observed: the
        hitch's speed is the same in both frames, ds^2 + d^2 dtheta_r^2 = v_t^2 + (L dtheta_t)^2, a
        quadratic in dtheta_r whose roots give phi too (the angle between the two velocities), nothing
        carried; but it needs the hitch to move well beyond quantisation, and its two roots meet on the
        circle of radius d^2 / k (0.53 m towards the faulted wheel with the default geometry; it grows as
        d^2), where it cannot tell them apart (review X: picked by the last phi, it latched onto the wrong
        root in a stop and turned the robot 49 deg/s). So: the observed turn over a window of samples in
        which the hitch moved OBSERVE_COUNTS (`_window`; a sample's counts alone made it depend on the SYNC
        rate), where the root's slope is at least MIN_ROOT_SLOPE of a straight's and its phi near the
        carried one (`_observe`), the root taken nearer the linear turn; the linear pair otherwise and
        inside the window;
        where neither gives a turn (the pair's determinant below MIN_LEVERAGE of |k|), or no robot wheel
        is good, the trailer's own turn, and the good wheel for the distance. The trailer's turn is not the
        robot's: at a corner's exit the trailer swings back while the
        robot drives straight (review V: taken as the robot's, 0.25 s of it cost 11 deg for good). With
        a measured phi (the end of a long gap, a jackknifed link) the linear pair alone."""
        good = self._good_wheel(dl, dr)
        v_t = 0.5 * (tl + tr)
        dtht = (tr - tl) / self._b_t
        if good is None:
            self._win = None
            return self._distance(dl, dr, tl, tr, dtht, self._phi_out), dtht, None
        w, k = good
        known = self._phi_out if phi is None else phi
        c, s = math.cos(known), math.sin(known)
        det = self._d * s - k * c
        paired = abs(det) >= MIN_LEVERAGE * abs(k)
        if paired:
            ds, dthr = (w * self._d * s - k * v_t) / det, (v_t - w * c) / det
        else:
            dthr = dtht
            ds = w - k * dthr
        if phi is not None:
            self._win = None
            return ds, dthr, None
        return self._window(w, k, v_t, self._L * dtht, ds, dthr, paired)

    def _window(self, w: float, k: float, v_t: float, lateral: float, ds: float, dthr: float,
                paired: bool) -> tuple[float, float, float | None]:
        """This sample's (ds, dtheta_r, observed phi or None) with the observation's window: the sample's
        w, v_t and L dtheta_t added to the window's sums (counts telescope: a sum is quantised by one count
        however many samples it has), and (ds, dtheta_r) as given (the linear pair's or the trailer's turn)
        until the hitch has moved `_observe_m` over the window. Then the window's sums are observed
        (`_observe`) and this sample's increments are what the window's observed distance and turn leave
        after those already integrated: the heading, the carried phi (phi += dtheta_r - dtheta_t) and a
        gap's sums take the window's observed turn; the position keeps its sample-by-sample path inside the
        window (about 3 cm of the hitch's travel; re-placed as one arc from the window's start instead, the
        bench's figures moved by under 0.5 cm in all). The window closes there, observed or not; it opens
        anew after a hitch angle seen since (`_phi_t`), with another good wheel, and wherever the phi-less
        branch did not come here (set to None); a sample with both robot wheels good comes here with their
        turn, and one without the trailer's frame is deferred (`step`). A sample's counts alone (before)
        made the observation depend on the SYNC rate: 20 counts a sample are 0.12 m/s at 100 Hz, 1.2 m/s
        at 1 kHz."""
        win = self._win
        if win is None or win.phi_t != self._phi_t or win.k != k:
            win = self._win = _Window(self._phi_t, k, self._phi_out)
        sum_w, sum_v, sum_lat = win.sum_w + w, win.sum_v + v_t, win.sum_lat + lateral
        hitch = math.hypot(sum_v, sum_lat)  # the hitch's travel over the window
        if hitch < self._observe_m:
            win.sum_w, win.sum_v, win.sum_lat, win.deferred = sum_w, sum_v, sum_lat, 0
            win.used_ds += ds
            win.used_dthr += dthr
            win.paired = win.paired and paired
            return ds, dthr, None
        self._win = None
        used_ds, used_dthr = win.used_ds, win.used_dthr
        predicted = used_dthr + dthr if paired and win.paired else None
        seen = self._observe(sum_w, k, sum_v, sum_lat, hitch, predicted, win.start_phi)
        if seen is None:
            return ds, dthr, None
        return seen[0] - used_ds, seen[1] - used_dthr, seen[2]

    def _observe(self, w: float, k: float, v_t: float, lateral: float, hitch: float,
                 predicted: float | None, start: float) -> tuple[float, float, float] | None:
        """The quadratic of `_one_wheel_and_trailer` over a window (w, v_t, lateral = L dtheta_t: its sums;
        hitch: the hitch's travel; start: the carried phi at its start): (ds, dtheta_r, phi at its end)
        of the root nearer the `predicted` turn (without one, of the root whose phi is nearer the carried
        one), or None where the roots meet or nearly (no real root, or a slope |d^2 dtheta_r - k ds| below
        MIN_ROOT_SLOPE of |k| times the hitch's travel, its value on a straight) and where its phi is more
        than MAX_OBSERVED_JUMP_RAD from the carried one. Over a window in which both vehicles turn: each
        sample's hitch travel in the trailer's frame is its travel in the robot's rotated by that sample's
        phi, so the sums (each in its own vehicle's frame) have the same length exactly where phi holds
        over the window (whatever the two turns: a steady corner), and otherwise to second order in phi's
        change over it if that is steady (about mid-window the first-order terms cancel; not if the hitch
        reverses within it), with phi at mid-window: phi + (dtheta_r - dtheta_t)/2 at its end, the carried one
        at mid-window start + (dtheta_r - dtheta_t)/2 for each root. Both roots are consistent sample by
        sample; a wrong one, once its phi had pulled the carried one over, was the root nearest the
        linear turn made from that phi, and kept the robot turning 48 deg/s on a straight after a corner
        towards the faulted wheel (review Y)."""
        a = k * k + self._d * self._d
        disc = (w * k) ** 2 - a * (w * w - v_t * v_t - lateral * lateral)
        if disc <= 0.0:
            return None
        root = math.sqrt(disc)
        towards = math.atan2(lateral, v_t)  # the hitch's displacement in the trailer's frame
        half_t = 0.5 * lateral / self._L  # half the trailer's turn over the window
        roots = []
        for dthr in ((w * k + root) / a, (w * k - root) / a):
            ds = w - k * dthr
            half = 0.5 * dthr - half_t  # half the change of phi over the window
            roots.append((ds, dthr, wrap_angle(towards - math.atan2(-self._d * dthr, ds) - start - half), half))
        if predicted is None:
            ds, dthr, off, half = min(roots, key=lambda r: abs(r[2]))
        else:
            ds, dthr, off, half = min(roots, key=lambda r: abs(r[1] - predicted))
        if abs(self._d * self._d * dthr - k * ds) < MIN_ROOT_SLOPE * abs(k) * hitch:
            return None
        if abs(off) > MAX_OBSERVED_JUMP_RAD:
            return None  # the other root, more likely than a hitch angle that jumped (review Y)
        return ds, dthr, wrap_angle(start + half + off + half)

    def _carried_phi(self, ds: float, dthr: float, tl: float | None, tr: float | None) -> float:
        """The last hitch angle carried on by the two vehicles' turns: the trailer's from its wheels, or
        from its kinematics (L dtheta_t = ds sin(phi) - d cos(phi) dtheta_r) when they are out."""
        phi = self._phi_out
        if tl is not None and tr is not None:
            dtht = (tr - tl) / self._b_t
        else:
            dtht = (ds * math.sin(phi) - self._d * math.cos(phi) * dthr) / self._L
        return wrap_angle(phi + dthr - dtht)

    def _good_wheel(self, dl: float | None, dr: float | None) -> tuple[float, float] | None:
        """The one good robot wheel as (w, k), w = ds + k dtheta_r, calibrated by the learned E_d and E_b
        as the two-wheel formulas are: w / (1 -+ alpha/2), k = -+ b (1 + beta)/2 for the left and the
        right wheel (the model dR - dL = alpha ds + b (1 + beta) dtheta_r, the left wheel reading
        1 - alpha/2 of its travel, the right 1 + alpha/2). None without one."""
        if dl is not None:
            side, w = -1.0, dl
        elif dr is not None:
            side, w = 1.0, dr
        else:
            return None
        return w / (1.0 + 0.5 * side * self._bumps.alpha), side * 0.5 * self._b_r * (1.0 + self._bumps.beta)

    def _distance(self, dl: float | None, dr: float | None, tl: float | None, tr: float | None,
                  dthr: float, phi: float) -> float:
        """The robot centre's distance with at most one good robot wheel: that wheel (calibrated,
        `_good_wheel`) and the heading change, ds = w - k dtheta_r; with none, the trailer's distance
        through the link (v_t = v cos(phi) + d w sin(phi))."""
        good = self._good_wheel(dl, dr)
        if good is not None:
            return good[0] - good[1] * dthr
        c = math.cos(phi)
        if tl is not None and tr is not None and abs(c) > 0.2:
            return (0.5 * (tl + tr) - self._d * dthr * math.sin(phi)) / c
        return 0.0

    def _solve_distance(self, dl: float | None, dr: float | None, tl: float | None, tr: float | None,
                        dphi: float, c: float, s: float, lever: float) -> float:
        """The robot centre's distance with at most one good robot wheel, with the hitch angle (at
        mid-sample; c = cos, s = sin, lever = L + d c). The kinematic heading change
        dtheta_r = ds gain - link_turn + dphi (gain = s/lever, link_turn = d c dphi/lever) is linear in
        ds, and so is what each wheel measures; solved together, exactly:

            one good wheel w = ds + k dtheta_r, both calibrated (`_good_wheel`; k = -b/2 left, +b/2 right):
                ds = (w - k (dphi - link_turn)) / (1 + k gain)
            the trailer's wheels (v_t = v c + d w s):
                ds = ((tL + tR)/2 lever - d L s dphi) / (L c + d)

        A denominator near 0 means that wheel's motion hardly depends on ds (the robot pivots about the
        good wheel; the trailer's axle pivots): below MIN_LEVERAGE (of 1, of `lever`: the wheel's error
        amplified more than 5-fold) the next source is used, and with none the sample's distance is 0."""
        good = self._good_wheel(dl, dr)
        if good is not None:
            w, k = good
            lever_w = 1.0 + k * s / lever
            if abs(lever_w) >= MIN_LEVERAGE:
                return (w - k * (dphi - self._d * c * dphi / lever)) / lever_w
        if tl is None or tr is None:
            return 0.0
        den = self._L * c + self._d
        if abs(den) < MIN_LEVERAGE * lever:
            return 0.0
        return (0.5 * (tl + tr) * lever - self._d * self._L * s * dphi) / den

    def _propagate(self, ds: float, q_theta: float) -> None:
        """Covariance of (x, y, theta) through one arc step: P = F P F^T + Q (six unique elements)."""
        pxx, pxy, pyy, pxt, pyt, ptt = self._p
        cth, sth = math.cos(self._thr), math.sin(self._thr)
        a, b = -ds * sth, ds * cth
        q_s = abs(ds) * ALONG_TRACK_M2_PER_M
        self._p = [pxx + 2.0 * a * pxt + a * a * ptt + q_s * cth * cth,
                   pxy + a * pyt + b * pxt + a * b * ptt + q_s * cth * sth,
                   pyy + 2.0 * b * pyt + b * b * ptt + q_s * sth * sth,
                   pxt + a * ptt, pyt + b * ptt, ptt + q_theta]

    def _output(self, sample: Sample, phi: float | None, corr_r: float = 0.0, corr_t: float = 0.0) -> Estimate:
        if phi is not None:
            self._phi_out = phi
        pxx, pxy, pyy, pxt, pyt, ptt = self._p
        ptt += self._r_heading
        robot = _new(Pose2D, (self._x, self._y, wrap_angle(self._thr)))
        return self._estimate(sample, robot, self._trailer_pose(robot, self._phi_out), phi, corr_r, corr_t,
                              cov=(pxx, pxy, pxt, pxy, pyy, pyt, pxt, pyt, ptt))
