"""The real-time loop: CAN frames in, SYNC out on a steady schedule, IPEC poses out over Zenoh.

One thread does everything that touches the estimator: receiving (`bus.recv_batch`: every frame
already queued, read straight from the socket by ipecd.rx; no can.Notifier, whose thread dies
silently), SYNC production, the pipeline, publishing, status, state saving and the systemd
watchdog. After its own SYNC the loop sleeps for a learnt hold (ipecd.coalesce) and takes what
has arrived at once, instead of waking once per answer. Other threads only hand work to it:
Zenoh's callback puts each `set_pose` request on a queue, in the order they came, and a thread of
its own waits briefly for the answer (zenoh_io); the Zenoh session is opened in a helper thread
so that a slow or absent router never holds the loop; the state file is written on a thread of
its own (ipecd.state_keeper) so that an fsync on slow storage never delays a frame.

Behaviour the operator sees (README reliability section):
- SYNC (sync.produce true) is sent at start + k * period on the monotonic clock: no drift. A slot the
  loop was too late for is skipped and counted (`sync.missed_slots`), never sent late in a burst.
  A full transmit queue is retried for at most a tenth of a period, then that SYNC is dropped and
  counted (`sync.send_failed`). With `sync.timer: kernel` (socketcan) the kernel's broadcast manager
  sends the SYNCs on its own timer instead, started whenever the bus is (re)opened; the daemon samples
  on the SYNCs the kernel loops back to its socket, as a follower does, and misses no slot when late.
- A bus that is missing, down or lost: status `waiting` (never open yet) or `degraded`, reopened
  with backoff; the loop, the status and the watchdog keep going. A silent bus is a status, never a
  watchdog failure. READY=1 is sent once the bus is open and Zenoh is up. A link that is down
  (ENETDOWN) keeps its socket; one SYNC every LINK_PROBE_S finds out when it is up again, and the
  schedule restarts from there; a follower, which sends nothing, learns it from the interface's
  flags (housekeeping). SYNC production starts once Zenoh is up (at most ZENOH_START_GRACE_S after
  start), so that every SYNC'd sample is published.
- Zenoh that cannot be opened (client mode without its router): estimation goes on, the status says
  why, the session is retried every ZENOH_RETRY_S in a helper thread (ipecd.zenoh_keeper); poses
  estimated meanwhile are counted as `unpublished`.
- A node none of whose answers was used for sync.stale_after_s (silent, or every frame an orphan, late
  or a duplicate): status `stale`, `stale_nodes` names it. Poses keep flowing
  (IPEC without a joint reading is dead reckoning; lost wheel frames cost no distance because the
  counts are cumulative) and are *marked*: each pose published meanwhile carries
  `"stale": [nodes]`. A sample that no node answered gives no pose at all (its seq is missing).
- WATCHDOG=1 is sent from this loop only, after an iteration that completed without an internal
  error: a hung or failing loop stops the pings and systemd restarts the unit.
- SIGTERM/SIGINT: STOPPING=1, drain the frames already received, estimate the open samples, save
  the state, publish a final status, undeclare, close the bus, exit 0.
- SIGHUP reloads the configuration file and applies what ipecd.hot_reload says is safe while running
  (publish.rate_hz, sync.stale_after_s, state_save_interval_s); other changed keys, and a
  zenoh.config_file whose content changed, are named in a warning and need a restart. The health
  rules (states, stale nodes, rates) are ipecd.health's.
"""

from __future__ import annotations

import logging
import signal
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

from ipecd import config, health, hot_reload, pose, signals, state_file
from ipecd.bus import ManagedBus, echoes_own_frames
from ipecd.coalesce import AnswerCoalescer
from ipecd.config import Config
from ipecd.core.geometry import trailer_from_robot, wrap_angle
from ipecd.core.types import Estimate, Pose2D
from ipecd.errors import ConfigError
from ipecd.pipeline import Pipeline, frame_id_name
from ipecd.sampler import NODES
from ipecd.set_pose_queue import SetPoseQueue
from ipecd.state_keeper import StateKeeper, saved_when
from ipecd.sync_timing import KernelIntervalTuner, SyncSchedule
from ipecd.systemd import Notifier
from ipecd.zenoh_keeper import ZenohKeeper

log = logging.getLogger(__name__)

MAX_WAIT_S = 0.05  # longest the loop sleeps in recv: bounds the reaction to signals and requests
STATUS_INTERVAL_S = 1.0
ZENOH_START_GRACE_S = 5.0  # SYNC waits this long at most for Zenoh at start, then estimation goes on without
RX_DROPS_QUIET_S = 60  # a minute without receive-queue drops ends an episode of them (logged anew)
LINK_PROBE_S = 0.2  # while the link is down, one SYNC this often tells when it is up again
DRAIN_MAX_FRAMES = 1000  # at shutdown
DRAIN_WAIT_S = 0.3  # at SIGTERM, the longest wait for answers to SYNCs already sent
RECV_BATCH = 16  # frames read at once; the next SYNC's time is looked at between batches
HOUSEKEEPING_S = 0.01  # status, stale check, requests: at most this often
# behind: the poses of a status interval left a median of more than BEHIND_PERIODS SYNC periods, and
# BEHIND_MIN_S, after their frames (below ~10 ms an age is the scheduler's time slice, not a queue)
BEHIND_PERIODS = 2.0
BEHIND_MIN_S = 0.01


class Daemon:
    """The daemon; `run()` returns the exit code. Collaborators are injectable for tests:
    `link_factory(cfg)` -> a DaemonLink-like object (default: a Zenoh session and DaemonLink),
    `estimator_factory(cfg)` (default: ipecd.core.make_estimator), `bus` (default: ManagedBus)."""

    def __init__(self, cfg: Config, *, reload: Callable[[], Config] | None = None,
                 notifier: Notifier | None = None, bus: ManagedBus | None = None,
                 link_factory: Callable[[Config], Any] | None = None,
                 estimator_factory: Callable[[Config], Any] | None = None) -> None:
        config.check_for_daemon(cfg)
        self.cfg = cfg
        self._reload_config = reload
        self.notifier = notifier or Notifier()
        self.bus = bus or ManagedBus(cfg.can, cfg.can.ids)
        if estimator_factory is None:
            from ipecd.core import make_estimator

            estimator_factory = make_estimator
        self.estimator = estimator_factory(cfg)
        # sync.timer kernel: the kernel sends the SYNCs and loops them back; they are used as received
        self._kernel_timer = cfg.sync.produce and cfg.sync.timer == "kernel"
        self._own_timer = cfg.sync.produce and not self._kernel_timer
        self.pipeline = Pipeline.from_config(cfg, self.estimator, own_sync=self._own_timer,
                                             own_echo=echoes_own_frames(cfg.can.interface))
        # the 256 SYNC frames never change: built once, not per send (a can.Message costs ~25 µs of CPU
        # cold at 100 Hz, a quarter of the send; docs/performance.md)
        self._sync_frames = [self.pipeline.codec.encode_sync(k) for k in range(256)]
        self.bus.on_controller_restart = self._controller_restarted
        self.state_keeper = StateKeeper(state_file.default_path(cfg.state_file),
                                        {"name": cfg.name, "channel": cfg.can.channel})

        self._stop = threading.Event()
        self._reload_requested = False
        self.set_poses = SetPoseQueue()  # from Zenoh's threads
        self.zenoh = ZenohKeeper(link_factory, lambda: self.latest_json, self.set_pose, self._stop)

        self.latest_json: str | None = None
        self._latest_msg: dict[str, Any] | None = None
        self.poses = 0
        self.decimated = 0
        self.unpublished = 0  # estimated while Zenoh was not up
        self.internal_errors = 0
        self.latency = health.Latency()
        self.age = health.PoseAge(max(BEHIND_PERIODS / cfg.sync.rate_hz, BEHIND_MIN_S))
        self._last_published_seq: int | None = None
        self._decimate_every = 1
        self._configure_runtime(cfg)

        self.sync_sent = 0
        self.sync_send_failed = 0
        self._sync_counter = 0
        self._next_link_probe = 0.0
        self._next_cycle_attempt = 0.0
        self._period_s = 1.0 / cfg.sync.rate_hz
        self.schedule = SyncSchedule(self._period_s)  # the own timer's slots
        self.kernel_tuner = KernelIntervalTuner(cfg.sync.rate_hz)  # sync.timer kernel: its interval
        self._coalescer = AnswerCoalescer(self._period_s)
        self._hold_until = 0.0  # after an own SYNC: the bus is not watched before this (ipecd.coalesce)

        self._started = time.monotonic()
        self._stale_watch = health.StaleWatch(NODES)  # on the answers used
        self._silent_watch = health.StaleWatch(NODES)  # on the frames heard: tells silent from unusable
        self.stale_nodes: list[str] = []
        self._foreign_logged_at = 1  # the count of foreign SYNCs at which the log says so next (1, 2, 4, ...)
        self._foreign_seen = 0  # foreign SYNCs counted at the last housekeeping
        self._foreign_at: float | None = None  # when that count last grew: a second master is `degraded`
        self._ready_sent = False
        self._ready_congestion_logged = False  # the notify socket's full queue is said once
        self._rx_dropped_seen = 0  # bus.rx_dropped at the last status
        self._rx_drop_seconds = 0  # statuses that found it higher, in this episode of drops
        self._rx_quiet_seconds = 0  # statuses since the last that did
        self._last_watchdog = 0.0
        self._next_status = 0.0
        self._next_save = 0.0
        self._next_housekeeping = 0.0
        self._last_state: str | None = None
        self._rates = health.FrameRates(self._started)
        self.resumed_from: dict[str, Any] | None = None

    # --- public ----------------------------------------------------------------------------------

    def run(self) -> int:
        """Run until stop(); returns 0 after a clean shutdown, 1 if a step of it failed (logged)."""
        self._install_signals()
        self.state_keeper.remove_temporaries()
        self._resume()
        self._started = time.monotonic()
        self._next_status = self._next_save = time.monotonic()
        self._next_save += self.cfg.state_save_interval_s
        try:
            while not self._stop.is_set():
                ok = self._iterate()
                self._watchdog(ok)
                if not ok:
                    self._stop.wait(MAX_WAIT_S)  # a persistent fault must not spin the CPU
        finally:
            clean = self._shutdown()
        return 0 if clean else 1

    @property
    def ready(self) -> bool:
        """The bus is open and Zenoh is up (READY=1 has been sent)."""
        return self._ready_sent

    def stop(self) -> None:
        """Ask the loop to finish (thread-safe; what SIGTERM does)."""
        self._stop.set()

    def request_reload(self) -> None:
        """Ask the loop to reload its configuration (what SIGHUP does)."""
        self._reload_requested = True

    def set_pose(self, request: Mapping[str, float]) -> Callable[[], str]:
        """The `<p>/set_pose` handler, called in Zenoh's callback, in the order the requests came: the
        request is queued for the loop now, and what is returned waits for the loop's answer (zenoh_io
        runs it in a thread of its own; ipecd.set_pose_queue)."""
        return self.set_poses.submit(Pose2D(request["x"], request["y"], request["theta"]))

    # --- the loop --------------------------------------------------------------------------------

    def _iterate(self) -> bool:
        """One pass; False if something went wrong inside (the watchdog is then not fed)."""
        try:
            if self._reload_requested:
                self._reload_requested = False
                self._reload()
            self.zenoh.ensure(self.cfg)
            self.bus.ensure_open()
            now = time.monotonic()
            if self.cfg.sync.produce and (self.zenoh.link is not None or now - self._started > ZENOH_START_GRACE_S):
                # once poses can go out, so that every SYNC'd sample is published
                if self._kernel_timer:
                    self._keep_kernel_cycle(now)
                else:
                    self._produce_sync(now)
                    now = time.monotonic()  # the drain before the SYNC, its send and its estimates took time
            wait = self._wait_s(now)
            if now < self._hold_until and wait > 0.0:  # the hold never reaches past the next SYNC's time
                time.sleep(min(self._hold_until - now, wait))
                now, wait = time.monotonic(), 0.0
            if self.bus.is_open:
                self._receive(wait, now + wait)
            else:
                self._stop.wait(wait)
            now = time.monotonic()
            if now >= self._next_housekeeping:
                self._next_housekeeping = now + HOUSEKEEPING_S
                self._housekeeping(now)
        except Exception:  # a bug must not kill the loop; the watchdog notices if it persists
            self.internal_errors += 1
            if self.internal_errors & (self.internal_errors - 1) == 0:
                log.exception("internal error in the main loop (%d so far)", self.internal_errors)
            return False
        return True

    def _receive(self, wait_s: float, until: float) -> None:
        """Wait up to `wait_s` for frames, then take every frame already queued until `until` (the
        next SYNC): a backlog is worked off before the next SYNC opens another sample. Frames come
        in batches of RECV_BATCH, so that a deep backlog is checked against `until` often."""
        frames = self.bus.recv_batch(wait_s, RECV_BATCH)
        while frames:
            for msg in frames:
                self._on_frame(msg)
            if len(frames) < RECV_BATCH or time.monotonic() >= until:
                break
            frames = self.bus.recv_batch(0.0, RECV_BATCH)

    def _housekeeping(self, now: float) -> None:
        """What does not need doing per frame: requests, the link, stale nodes, status, state file, READY."""
        self._serve_set_poses()
        self.bus.check_link()
        self._check_stale(now)
        self._check_foreign_syncs(now)
        if now >= self._next_status or self._state(now) != self._last_state:
            self._publish_status(now)
        if now >= self._next_save:
            self._next_save = now + self.cfg.state_save_interval_s
            self.state_keeper.save(self._latest_msg, wait=False)
        self._maybe_ready()

    def _wait_s(self, now: float) -> float:
        # the status is due at _next_status, but only a housekeeping publishes it: waking before the
        # next one would find nothing to do, again and again, a spin of up to HOUSEKEEPING_S a second
        wait = min(MAX_WAIT_S, max(self._next_status, self._next_housekeeping) - now)
        due = self.schedule.due_at()
        if due is not None:
            wait = min(wait, due - now)
        elif self._own_timer and self.bus.link_down:  # no schedule while the link is down: the next probe
            wait = min(wait, self._next_link_probe - now)
        return max(0.0, wait)

    def _produce_sync(self, now: float) -> None:
        if not self.bus.is_open:
            self.schedule.restart()  # when the bus is back
            return
        if self.bus.link_down:  # a SYNC now and then is the probe: its success says the link is back
            self.schedule.restart()  # from the probe that finds the link up
            if now < self._next_link_probe:
                return
            self._next_link_probe = now + LINK_PROBE_S
        if not self.schedule.take(now):
            return
        # Answers the kernel queued before this SYNC go first, so the sampler sees the bus order
        # (the order a candump of the same bus shows, and so `ipecd replay` of it).
        self._receive(0.0, now + 0.5 * self._period_s)
        if not self.bus.send(self._sync_frames[self._sync_counter], budget_s=0.1 * self._period_s):
            self.sync_send_failed += 1
            return
        self.sync_sent += 1
        self._hold_until = time.monotonic() + self._coalescer.hold_s  # from the send, not the loop's wake-up
        t0, stamp = time.perf_counter(), time.time()
        estimates = self.pipeline.on_own_sync(self._sync_counter, stamp)
        self._sync_counter = (self._sync_counter + 1) % 256
        if estimates:
            self._publish_all(estimates, t0, stamp)

    def _keep_kernel_cycle(self, now: float) -> None:
        """sync.timer kernel: start the kernel's SYNC cycle on each open of the bus, its counters going
        on from the last SYNC seen so that a reopen is no counter jump. Retried every LINK_PROBE_S."""
        if not self.bus.is_open or self.bus.cycling:  # a closed bus takes its cycle with it
            return
        if now < self._next_cycle_attempt:
            return
        self._next_cycle_attempt = now + LINK_PROBE_S
        last = self.pipeline.sampler.last_counter
        first = 0 if last is None else (last + 1) % 256
        frames = self._sync_frames[first:] + self._sync_frames[:first]
        if self.bus.start_cycle(frames, self.kernel_tuner.interval_s):
            self.kernel_tuner.restart()
            log.info("SYNC: the kernel sends it every %.3f ms from counter %d on (sync.timer kernel)",
                     1e3 * self.kernel_tuner.interval_s, first)

    def _tune_kernel_cycle(self) -> None:
        """sync.timer kernel, at each status: the kernel timer's interval tuned (ipecd.sync_timing)."""
        sampler = self.pipeline.sampler
        interval = self.kernel_tuner.look(sampler.last_sync, (sampler.stats.counter_gaps + sampler.stats.sync_jumps,
                                                              self.bus.opens), self.bus.link_down, self.bus.cycling)
        if interval is not None and self.bus.retune_cycle(interval):
            self.kernel_tuner.interval_s = interval

    def _controller_restarted(self, why: str) -> None:
        """Called by the bus, on this thread, before the frames that came after the restart are worked:
        a bus-off among them is kept."""
        was = self.pipeline.bus_state.state
        if self.pipeline.bus_state.reset():
            log.info("CAN %s: %s: the controller is error-active again (it was %s)", self.cfg.can.channel, why, was)

    def _on_frame(self, msg: Any) -> None:
        """One frame through the pipeline, its poses published. An error on the way (a bug the frame
        hits) is counted and logged at 1, 2, 4, 8, ... occurrences, and the loop goes on at full pace:
        the rest of the batch is worked, the SYNC kept on time and the watchdog fed (it had slowed the
        loop to 20..40 Hz, one 50 ms back-off a pass, and thinned the pings, for a bad input)."""
        t0 = time.perf_counter()
        try:
            estimates = self.pipeline.on_frame(msg)
            if estimates:
                self._publish_all(estimates, t0, msg.timestamp)
                if self._own_timer:
                    self._coalescer.add(msg.timestamp - estimates[-1].stamp)
        except Exception:
            self.internal_errors += 1
            if self.internal_errors & (self.internal_errors - 1) == 0:
                log.exception("internal error on frame %s (%d so far)", msg, self.internal_errors)

    def _publish_all(self, estimates: list[Estimate], t0: float, stamp: float) -> None:
        """Publish what one frame (or own SYNC) completed; `t0` is when it was taken, `stamp` its bus stamp
        (an own SYNC's: its send time)."""
        put_before = self.poses
        for est in estimates:
            self._publish(est)
        if self.poses != put_before:  # a sample decimated away, or with no link, published nothing
            self.latency.add(time.perf_counter() - t0)
            self.age.add(time.time() - stamp)

    def _publish(self, est: Estimate) -> None:
        msg = pose.estimate_message(est)
        if self.stale_nodes:  # as of the last housekeeping: without a node that answered since
            stale = self._stale_watch.still_stale(self.stale_nodes, self.pipeline.node_answers_used)
            if stale:
                msg["stale"] = stale
        if self._decimate_every > 1:  # publish.rate_hz: seq steps by this, and by twice this or more for a lost pose
            msg["decimation"] = self._decimate_every
        text = pose.dumps(msg)
        self.latest_json = text
        self._latest_msg = msg
        last = self._last_published_seq
        if last is not None and est.seq - last < self._decimate_every:
            self.decimated += 1
            return
        self._last_published_seq = est.seq
        link = self.zenoh.link
        if link is not None:
            link.put_pose(text)
            self.poses += 1
        else:
            self.unpublished += 1

    def _serve_set_poses(self) -> None:
        self.set_poses.serve(self._apply_set_pose)

    def _apply_set_pose(self, new_pose: Pose2D) -> str:
        """Set the robot pose; the answer is the pose message as it now stands (trailer from phi)."""
        new_pose = Pose2D(new_pose.x, new_pose.y, wrap_angle(new_pose.theta))  # as every pose: (-pi, pi]
        self.estimator.set_pose(new_pose)
        last = self._latest_msg or {}
        phi = last.get("phi")
        trailer = trailer_from_robot(new_pose, phi or 0.0, self.cfg.hitch.offset_m, self.cfg.hitch.link_length_m)
        msg = {**last, "seq": last.get("seq"), "stamp": last.get("stamp"), "frame_id": pose.FRAME_ID,
               "robot": {"x": new_pose.x, "y": new_pose.y, "theta": new_pose.theta},
               "trailer": {"x": trailer.x, "y": trailer.y, "theta": trailer.theta}, "phi": phi,
               "correction": {"robot": 0.0, "trailer": 0.0}, "method": self.estimator.method}
        msg.pop("stale", None)
        msg.pop("covariance", None)  # the estimator's starts again from zero: the last one is not this pose's
        text = pose.dumps(msg)
        self.latest_json, self._latest_msg = text, msg
        self.state_keeper.save(self._latest_msg, wait=False)
        log.info("pose set to x=%.3f y=%.3f theta=%.4f", *new_pose)
        return text

    # --- health ----------------------------------------------------------------------------------

    def _check_stale(self, now: float) -> None:
        """A node is stale when none of its answers went into a sample for sync.stale_after_s: silent,
        or heard but never usable (orphans, late, duplicates), which the log tells apart."""
        after_s, working = self.cfg.sync.stale_after_s, self.bus.working
        heard = any(self.pipeline.node_frames.values())  # before, the daemon is `waiting`, and no node stale
        stale = self._stale_watch.update(self.pipeline.node_answers_used, working, now, after_s, heard)
        silent = self._silent_watch.update(self.pipeline.node_frames, working, now, after_s, heard)
        if stale != self.stale_nodes:
            if stale:
                log.warning("no usable answer from %s for %.2f s: stale", ", ".join(
                    n if n in silent else f"{n} (heard, but its frames are orphans, late or duplicates: "
                    f"nodes.{n} in the status)" for n in stale), after_s)
            else:
                log.info("all nodes answering again")
            self.stale_nodes = stale

    def _check_foreign_syncs(self, now: float) -> None:
        """SYNCs this daemon did not send, while it sends them: a second master on the bus (a second
        ipecd on it, a node set up as master), whose counters interleave with ours and cost samples.
        Said at the 1st, 2nd, 4th, 8th, ... so that a steady second master does not flood the log, and
        `degraded` until none came for sync.stale_after_s."""
        foreign = self.pipeline.foreign_syncs
        if foreign > self._foreign_seen:
            self._foreign_seen, self._foreign_at = foreign, now
        if foreign >= self._foreign_logged_at:
            late = (" or this daemon's own SYNCs echoed later than the echo window (a stalled host: compare "
                    "own_sync_echoes in the status)") if self.pipeline.own_echo else ""
            log.warning("CAN %s: %d SYNC(s) received that this daemon did not send (foreign_syncs): another SYNC "
                        "master on the bus? (a second ipecd on it, a node set up as master%s); two masters "
                        "interleave their counters and the samples lose answers", self.cfg.can.channel, foreign, late)
            self._foreign_logged_at = 2 * foreign

    def _state(self, now: float) -> str:
        second_master = self._foreign_at is not None and now - self._foreign_at < self.cfg.sync.stale_after_s
        return health.state(bus_open=self.bus.is_open, bus_ever_opened=self.bus.opens > 0,
                            link_down=self.bus.link_down, controller=self.pipeline.bus_state.state,
                            any_node_heard=any(self.pipeline.node_frames.values()), stale_nodes=self.stale_nodes,
                            zenoh_up=self.zenoh.link is not None, second_master=second_master)

    def status(self, now: float | None = None) -> dict[str, Any]:
        """The `<p>/status` message."""
        now = time.monotonic() if now is None else now
        counters = self.pipeline.counters()
        sampler = counters.pop("sampler")
        latency = self.kernel_tuner.last_latency_s if self._kernel_timer else None
        return {
            "state": self._state(now),
            "stamp": time.time(),
            "uptime_s": round(now - self._started, 3),
            "fps": self._rates.fps,
            "samples": sampler["samples"],
            "poses": self.poses,
            "counter_gaps": sampler["counter_gaps"],
            "duplicates": sampler["duplicates"],
            "late": sampler["late"],
            "orphans": sampler["orphans"],
            "incomplete": sampler["incomplete"],
            "decode_errors": counters.pop("decode_errors"),
            "error_frames": counters["bus"]["error_frames"],
            "bus": {**counters.pop("bus"), "interface": self.cfg.can.interface, "channel": self.cfg.can.channel,
                    "open": self.bus.is_open, "link_down": self.bus.link_down, "last_error": self.bus.last_error,
                    "opens": self.bus.opens, "losses": self.bus.losses, "send_retries": self.bus.send_retries,
                    "send_dropped": self.bus.send_dropped, "undecodable": self.bus.undecodable,
                    "receive_buffer_bytes": self.bus.receive_buffer_bytes, "rx_dropped": self.bus.rx_dropped},
            "rejected_deltas": health.rejected_deltas(counters["estimator"]),
            "corrections": counters.pop("corrections"),
            "latency_ms": self.latency.as_dict(),
            "age_ms": self.age.as_dict(),
            "behind": self.age.behind,
            "stale_nodes": self.stale_nodes,
            "sync": {"produce": self.cfg.sync.produce, "timer": self.cfg.sync.timer, "rate_hz": self.cfg.sync.rate_hz,
                     "sent": self._kernel_sent() if self._kernel_timer else self.sync_sent,
                     "missed_slots": self.schedule.missed_slots, "send_failed": self.sync_send_failed,
                     "kernel_cycle": self.bus.cycling,
                     "kernel_interval_us": (round(1e6 * self.kernel_tuner.interval_s, 1) if self._kernel_timer
                                            else None),
                     "kernel_latency_us": None if latency is None else round(1e6 * latency, 1)},
            "sampler": sampler,
            "zenoh": self.zenoh.status(),
            "decimated": self.decimated,
            "unpublished": self.unpublished,
            "internal_errors": self.internal_errors,
            "state_file": self.state_keeper.status(now),
            "method": self.cfg.estimator.method,
            **counters,
        }

    def _publish_status(self, now: float) -> None:
        if self._kernel_timer:
            self._tune_kernel_cycle()
        self._update_fps(now)
        self.zenoh.watch_reach(now)
        self._judge_age()
        self._watch_drops()
        message = self.status(now)
        self._last_state = message["state"]
        self._next_status = now + STATUS_INTERVAL_S
        if self.zenoh.link is not None:
            self.zenoh.link.put_status(pose.dumps(message))
        self.notifier.status(f"{message['state']}: {message['samples']} samples, {message['poses']} poses, "
                             f"{message['counter_gaps']} gaps" + (f", stale {','.join(self.stale_nodes)}"
                                                                  if self.stale_nodes else ""))

    def _judge_age(self) -> None:
        """Behind or not, on the poses since the last status; a change is logged."""
        was = self.age.behind
        if self.age.judge() and not was:
            log.warning("behind the bus: poses leave %.0f ms (median) after their frames, more than %.0f ms; frames "
                        "wait in the queue (the daemon stalled, or sync.rate_hz %g is too high for this machine)",
                        1e3 * (self.age.median_s or 0.0), 1e3 * self.age.behind_s, self.cfg.sync.rate_hz)
        elif was and not self.age.behind:
            log.info("caught up with the bus: %s", "no pose put in the last second" if self.age.median_s is None
                     else f"poses leave {1e3 * self.age.median_s:.1f} ms (median) after their frames")

    def _watch_drops(self) -> None:
        """Frames the kernel dropped from the socket's full receive queue (`bus.rx_dropped`), looked at
        once a second: logged at the 1st, 2nd, 4th, 8th, ... second that finds more, counted again from
        the 1st after RX_DROPS_QUIET_S without (a new episode days later is said at once)."""
        dropped = self.bus.rx_dropped
        if dropped is None or dropped <= self._rx_dropped_seen:
            self._rx_quiet_seconds += 1
            if self._rx_quiet_seconds >= RX_DROPS_QUIET_S:  # that episode is over: the next is said at once
                self._rx_drop_seconds = 0
            return
        self._rx_quiet_seconds = 0
        self._rx_drop_seconds += 1
        if self._rx_drop_seconds & (self._rx_drop_seconds - 1) == 0:
            log.warning("the kernel dropped %d frames: the bus socket's receive queue (%s bytes) was full, the "
                        "daemon stalled longer than it holds (%d in all; logged at the 1st, 2nd, 4th, ... second "
                        "with drops)", dropped - self._rx_dropped_seen, self.bus.receive_buffer_bytes, dropped)
        self._rx_dropped_seen = dropped

    def _update_fps(self, now: float) -> None:
        counts = {frame_id_name(k): v for k, v in self.pipeline.frames_by_id.items()}
        if self._own_timer:  # socketcan does not loop a socket's own frames back; the kernel's it does
            counts[config.can_id_text(self.cfg.can.ids.sync)] = self.sync_sent
        self._rates.update(counts, now)

    def _kernel_sent(self) -> int:
        """sync.timer kernel: the SYNCs the kernel looped back, which is all the daemon can know of them."""
        return self.pipeline.frames_by_id.get(self.cfg.can.ids.sync, 0)

    def _maybe_ready(self) -> None:
        """READY=1 once the bus is open and Zenoh is up. A notify socket that is full (the manager busy,
        at boot or a daemon-reload) drops the datagram: it is sent again at the next pass until it
        goes, since a READY=1 lost would leave the unit "activating" for good (TimeoutStartSec=infinity).
        A socket that refuses it (gone, or not a socket) is said once, and not tried again."""
        if self._ready_sent or not self.bus.is_open or self.zenoh.link is None:
            return
        if self.notifier.enabled and not self.notifier.ready(
                f"running on {self.cfg.can.interface} {self.cfg.can.channel}"):
            if self.notifier.congested:
                if not self._ready_congestion_logged:
                    self._ready_congestion_logged = True
                    log.warning("systemd's notify socket did not take READY=1 (its queue is full): trying "
                                "again until it does")
                return
            log.warning("systemd's notify socket refused READY=1 (%s): not sent", self.notifier.last_error)
        self._ready_sent = True
        log.info("ready: CAN %s %s, poses on %s/pose", self.cfg.can.interface, self.cfg.can.channel,
                 self.cfg.key_prefix)

    def _watchdog(self, good_iteration: bool) -> None:
        interval = self.notifier.watchdog_interval_s
        if interval is None or not good_iteration:
            return
        now = time.monotonic()
        if now - self._last_watchdog >= interval and self.notifier.watchdog_ping():
            self._last_watchdog = now  # only a ping that went: one a full notify socket dropped goes next pass

    # --- configuration, state, signals -------------------------------------------------------------

    def _configure_runtime(self, cfg: Config) -> None:
        self._decimate_every = config.decimation(cfg)

    def _reload(self) -> None:
        if self._reload_config is None:
            log.warning("SIGHUP: no configuration file to reload")
            return
        try:
            new = self._reload_config()
            safe, unsafe = hot_reload.changes(self.cfg, new, self.zenoh.file_digest)
            applied = hot_reload.apply(self.cfg, safe) if safe else self.cfg  # checked with the running rate
        except ConfigError as exc:
            log.error("SIGHUP: configuration not reloaded, keeping the running one: %s", exc)
            return
        if unsafe:
            log.warning("SIGHUP: %s changed but need a restart; not applied", ", ".join(unsafe))
        if not safe:
            if not unsafe:  # after the warning, "nothing to apply" read as if nothing had changed
                log.info("SIGHUP: nothing to apply")
            return
        self.cfg = applied
        self._configure_runtime(self.cfg)
        # a shorter interval counts from now, not after the old one has run out (up to an hour)
        self._next_save = min(self._next_save, time.monotonic() + self.cfg.state_save_interval_s)
        log.info("SIGHUP: applied %s", ", ".join(f"{k}={v!r}" for k, v in safe.items()))

    def _resume(self) -> None:
        if not self.cfg.resume:
            return
        saved = self.state_keeper.resume()
        if saved is None:
            return
        robot = state_file.robot_pose(saved)
        robot = Pose2D(robot.x, robot.y, wrap_angle(robot.theta))  # as every pose: (-pi, pi]
        self.estimator.set_pose(robot)
        self.resumed_from = saved
        # what `<p>/state` answers until the first pose: not the last run's stale nodes, decimation or
        # covariance (the estimator's starts again from zero), which this run has not seen
        resumed = {k: v for k, v in saved.items() if k not in ("stale", "covariance", "decimation")}
        resumed["robot"] = {**saved["robot"], "theta": robot.theta}
        self._latest_msg, self.latest_json = resumed, pose.dumps(resumed)
        log.info("resumed from %s: x=%.3f y=%.3f theta=%.4f (seq %s, %s)", self.state_keeper.path, *robot,
                 saved.get("seq"), saved_when(saved.get("stamp")))

    def _install_signals(self) -> None:
        if threading.current_thread() is not threading.main_thread():
            return  # embedded (tests, demo): the owner calls stop() / request_reload()
        signals.handle({signal.SIGTERM: self.stop, signal.SIGINT: self.stop, signal.SIGHUP: self.request_reload})

    def _shutdown(self) -> bool:
        """Stop: the answers on their way, the last samples, the save, the final status, Zenoh, the bus.
        Each step on its own: one that fails (a bug) is logged and counted in internal_errors, and the
        others are still done. False if one failed."""
        step = self._shutdown_step
        ok = step("telling systemd it stops", lambda: self.notifier.stopping("stopping"))
        ok &= step("ending the kernel's SYNC cycle", self.bus.stop_cycle)
        ok &= step("taking the answers already on their way", self._drain)
        ok &= step("estimating the samples still open", self._flush_samples)
        ok &= step("saving the pose", lambda: self.state_keeper.save(self._latest_msg, wait=True))
        if self.zenoh.thread is not None:
            link_thread = self.zenoh.thread
            ok &= step("waiting for the Zenoh session being opened", lambda: link_thread.join(timeout=0.5))
        if self.zenoh.link is not None:
            ok &= step("sending the final status", self._put_final_status)
            ok &= step("closing Zenoh", self.zenoh.close)
        ok &= step("closing the bus", self.bus.close)
        ok &= step("closing the systemd notify socket", self.notifier.close)
        log.info("stopped: %d samples, %d poses%s", self.pipeline.sampler.stats.samples, self.poses,
                 "" if ok else " (a step of the stop failed, see above)")
        return ok

    def _shutdown_step(self, what: str, action: Callable[[], object]) -> bool:
        try:
            action()
        except Exception:
            self.internal_errors += 1
            log.exception("stop: %s failed; the stop goes on", what)
            return False
        return True

    def _drain(self) -> None:
        # No more SYNCs; the answers to those already sent are still on their way: wait for them a
        # little (never longer than the answer window), so the last samples are used complete.
        deadline = time.monotonic() + min(self.cfg.sync.answer_window_s, DRAIN_WAIT_S)
        for _ in range(DRAIN_MAX_FRAMES):
            if not self.bus.is_open:
                break
            wait = max(0.0, deadline - time.monotonic()) if self.pipeline.sampler.pending else 0.0
            msg = self.bus.recv(wait)
            if msg is None:
                break
            self._on_frame(msg)

    def _flush_samples(self) -> None:
        estimates = self.pipeline.flush()
        if estimates:
            self._publish_all(estimates, time.perf_counter(), time.time())  # closed now, by the shutdown

    def _put_final_status(self) -> None:
        final = self.status()
        final["final"] = True
        self.zenoh.link.put_status(pose.dumps(final))



def run(cfg: Config, reload: Callable[[], Config] | None = None) -> int:
    """Run the daemon with this configuration until SIGTERM; the exit code."""
    return Daemon(cfg, reload=reload).run()
