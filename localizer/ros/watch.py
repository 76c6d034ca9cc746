"""The lost-robot watchdog on a live robot: `WatchLink` runs a `localizer.watch.Watchdog` over a `RosLink`.

It takes each scan the node receives (``/scan``, with its ``/odom`` pose) and the
navigation stack's pose at it, from whichever is there (`WatchLink.pose_source` says which):

- TF ``map`` → ``odom`` on ``/tf`` (the last one), composed with the scan's ``/odom`` pose;
- else the last TF ``map`` → base or the last ``/amcl_pose``
  (geometry_msgs/PoseWithCovarianceStamped), carried to the scan's time by the odometry
  between them (AMCL publishes only after the robot moved; without odometry, as it is).

``/tf`` is read only where ``tf2_msgs`` is installed (a ROS install has it; the package
index does not), so a pip-only install watches ``/amcl_pose``.

One thread (``globloc-watch``) steps the watchdog, scan by scan; the global search a doubt
asks for runs in one worker thread (``step(search=False)``, `Watchdog.search`), and its
answer goes back to `Watchdog.resolve` on the watch thread, so that step and resolve never
run at once and scoring keeps up while a search runs. A request made while a search is
in flight is dropped (the watchdog asks again). The watchdog watches the map it was
given (the file's, calibrated); the robot's ``/map`` is only compared with it.

It reports in ROS's own terms: ``diagnostic_msgs/DiagnosticArray`` on ``/diagnostics``
(OK tracking, WARN doubtful, ERROR lost) once a second and at each change of state, and
the state as JSON (``std_msgs/String``) on ``/globloc/watch``. It publishes on
``/initialpose`` only through `WatchLink.send_proposal`: the panel's click, or with
``auto_recover`` a trusted proposal, at most once per hold-off.
"""

from __future__ import annotations

import dataclasses
import json
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

from ..errors import LocalizerError, format_error, one_line
from ..geometry import Pose, compose, invert
from ..hypotheses import Candidate, Hypotheses
from ..scans.laserscan import LaserScan
from ..scans.odom import _planar, odometry_pose
from ..scans.tf import _BASE_FRAMES, _frame
from ..watch import Proposal, SearchRequest, Watchdog, WatchStep
from .convert import stamp_seconds
from .node import RosLink
from .status import PublishResult
from .watch_view import WatchView, map_note

AMCL_TOPIC = "/amcl_pose"
DIAGNOSTICS_TOPIC = "/diagnostics"
STATUS_TOPIC = "/globloc/watch"
#: The name the watchdog's status has in ``/diagnostics`` (rqt_robot_monitor groups by it).
DIAGNOSTIC_NAME = "globloc: localization watchdog"
#: Steps kept for a page (at 10 Hz, a minute).
KEEP_STEPS = 600
#: Scans taken from the node each poll: five seconds at 10 Hz, so a stalled poll misses none.
POLL_SCANS = 50
#: A scan whose odometry has not arrived yet waits this long for it [s] (then goes without).
ODOM_WAIT_S = 0.3
#: How often the watch thread looks for new scans and the diagnostics go out [s].
POLL_S, REPORT_S = 0.03, 1.0
_LEVELS = {"tracking": 0, "doubtful": 1, "lost": 2}


class WatchLink:
    """The watchdog over a running `RosLink` (see the module docstring); thread-safe. `close` stops it.

    Parameters
    ----------
    link : the running node (its owner closes it).
    dog : the watchdog, over the calibrated map.
    map_name : how the watched map is named in the status (its file).
    auto_recover : publish each proposal on ``/initialpose`` (trusted only, once per hold-off).
    stack_topic : the stack's ``PoseWithCovarianceStamped`` topic.
    on_step, on_log : called on the watch thread with each step and each line worth logging.
    """

    def __init__(self, link: RosLink, dog: Watchdog, map_name: str = "the map", *, auto_recover: bool = False,
                 stack_topic: str = AMCL_TOPIC, on_step: Callable[[WatchStep], None] | None = None,
                 on_log: Callable[[str], None] | None = None) -> None:
        from geometry_msgs.msg import PoseWithCovarianceStamped
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        self.link, self.dog, self.map_name, self.auto_recover = link, dog, map_name, auto_recover
        self.stack_topic = stack_topic
        self.on_step, self.on_log = on_step, on_log
        self._lock = threading.Lock()
        self._stack: tuple[float, Pose, str] | None = None  # stamp, pose, whence: /amcl_pose or TF map -> base
        self._map_odom: tuple[float, Pose] | None = None
        self._stack_note = ""
        self._note = ""
        self._steps: deque[WatchStep] = deque(maxlen=KEEP_STEPS)
        self._last: WatchStep | None = None
        self._last_scan: LaserScan | None = None
        self._last_stamp = -math.inf
        self._seen: dict[float, float] = {}
        self._received = 0
        self._stack_odom: tuple[float, Pose] | None = None  # the odometry at the stack pose's stamp, once known
        self._counts = {"steps": 0, "scored": 0, "timed": 0, "searches": 0, "published": 0}
        self._cpu_scored = 0.0
        self._proposal: tuple[Proposal, Candidate, SearchRequest] | None = None
        self._last_publish = -math.inf
        self._map_generation = -1
        self._map_note = map_note(dog.prepared.grid, None, map_name)
        self._search: tuple[SearchRequest, Future[Hypotheses | LocalizerError]] | None = None
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="globloc-watch-search")
        node = link.node
        # reliable and volatile: matches AMCL's reliable, transient-local publisher and a plain one
        node.create_subscription(PoseWithCovarianceStamped, stack_topic, self._on_stack_pose,
                                 QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        self._tf = self._subscribe_tf()
        self._diag = self._publisher("diagnostic_msgs", "DiagnosticArray", DIAGNOSTICS_TOPIC)
        self._status = self._publisher("std_msgs", "String", STATUS_TOPIC)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="globloc-watch", daemon=True)
        self._thread.start()

    def _subscribe_tf(self) -> bool:
        """``/tf`` as tf2's listener takes it, where tf2_msgs is installed; whether it is read."""
        try:
            from tf2_msgs.msg import TFMessage
        except ImportError:
            return False
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        self.link.node.create_subscription(TFMessage, "/tf", self._on_tf,
                                           QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
        return True

    def _publisher(self, package: str, name: str, topic: str) -> tuple[Any, type] | None:
        """A publisher of ``package/name`` on ``topic``, or ``None`` (said once in the note) when it is missing."""
        import importlib

        try:
            msg_type = getattr(importlib.import_module(f"{package}.msg"), name)
        except (ImportError, AttributeError):
            pip = package.replace("_", "-")
            self._note = one_line(f"{self._note} {topic} not published ({package} is not installed: "
                                  f"pip install ros-{pip})".strip())
            return None
        return self.link.node.create_publisher(msg_type, topic, 10), msg_type

    # ------------------------------------------------------------------ node side (spin thread)
    def _on_stack_pose(self, msg: Any) -> None:
        try:
            pose = odometry_pose(msg, self.stack_topic, "stack pose")
            stamp = stamp_seconds(msg, self.stack_topic)
        except LocalizerError as err:
            with self._lock:
                self._stack_note = format_error(err)
            return
        with self._lock:
            self._stack, self._stack_note = (stamp, pose, self.stack_topic), ""

    def _on_tf(self, msg: Any) -> None:
        """``map`` → ``odom`` and ``map`` → base links of a ``tf2_msgs/TFMessage``; the others are not ours."""
        where = "/tf"
        for tf in getattr(msg, "transforms", ()):  # one bad transform does not cost the others
            try:
                parent, child = _frame(tf.header.frame_id), _frame(tf.child_frame_id)
                if parent != "map" or (child != "odom" and child not in _BASE_FRAMES):
                    continue
                pose = _planar(tf.transform.translation, tf.transform.rotation, where, f"transform map -> {child}")
                stamp = stamp_seconds(tf, where)
            except LocalizerError as err:
                with self._lock:
                    self._stack_note = format_error(err)
                continue
            except AttributeError:
                with self._lock:
                    self._stack_note = f"{where}: a transform without the fields of geometry_msgs/TransformStamped"
                continue
            with self._lock:
                if child == "odom":
                    self._map_odom = (stamp, pose)
                else:
                    self._stack = (stamp, pose, f"TF map -> {child}")
                self._stack_note = ""

    # ------------------------------------------------------------------ watch thread
    def _run(self) -> None:
        next_report = 0.0
        while not self._stop.wait(POLL_S):
            try:
                changed = self._collect() | self._take_scans()
                now = time.monotonic()
                if changed or now >= next_report:
                    next_report = now + REPORT_S
                    self._report()
            except Exception as err:  # never let one bad scan or a closing context end the watch
                if self._stop.is_set():
                    return
                with self._lock:
                    self._note = f"watch: {one_line(format_error(err))}"

    def stack_pose_at(self, stamp: float, odom: Pose | None) -> Pose | None:
        """The stack's last pose, carried to ``stamp`` by the odometry since it (as it is without odometry)."""
        with self._lock:
            stack, map_odom = self._stack, self._map_odom
        if map_odom is not None and odom is not None:
            return compose(map_odom[1], odom)
        if stack is None:
            return None
        then = None
        if odom is not None:
            known = self._stack_odom  # the watch thread's own: one interpolation per stack pose, not per scan
            then = known[1] if known is not None and known[0] == stack[0] else self.link.odometry(stack[0])
            if then is not None:
                self._stack_odom = (stack[0], then)
        return stack[1] if then is None or odom is None else compose(stack[1], compose(invert(then), odom))

    @property
    def pose_source(self) -> str:
        """Where the stack's pose comes from, in words."""
        odom = self.link.config.odom_topic
        with self._lock:
            stack, map_odom = self._stack, self._map_odom
        if map_odom is not None:
            return f"TF map -> odom (/tf, the last one) with each scan's {odom}"
        if stack is not None:
            return f"{stack[2]} (the last one, carried to each scan by {odom})"
        tf = "" if self._tf else "; TF map -> base not read (tf2_msgs is not installed here)"
        return f"waiting for {self.stack_topic}{' or TF map -> odom' if self._tf else ''}{tf}"

    def _take_scans(self) -> bool:
        """Step the watchdog over the scans that arrived; whether the state changed."""
        changed = False
        now = time.monotonic()
        received = self.link.scans_received
        if received == self._received and not self._seen:
            return False  # nothing new: completing the kept scans again costs milliseconds
        self._received = received
        scans = self.link.scans(POLL_SCANS)
        if scans and scans[-1].stamp < self._last_stamp:
            # the newest scan is older than the last one watched: the clock went back (a bag
            # replayed again, a simulation reset); watch the scans since the jump, on the new time
            scans = scans[max((k for k in range(1, len(scans)) if scans[k].stamp < scans[k - 1].stamp), default=0):]
            self._last_stamp = -math.inf
            self._seen.clear()
            self._log("the scans' clock went back (a bag replayed, a simulation reset): watching on the new time")
        for scan in scans:
            if scan.stamp <= self._last_stamp:
                continue
            first = self._seen.setdefault(scan.stamp, now)
            if scan.odom_pose is None and now - first < ODOM_WAIT_S:
                break  # its odometry may be on the way
            self._seen.pop(scan.stamp, None)
            self._last_stamp = scan.stamp
            changed |= self._step(scan)
        if len(self._seen) > POLL_SCANS:
            self._seen.clear()
        return changed

    def _step(self, scan: LaserScan) -> bool:
        stack = self.stack_pose_at(scan.stamp, scan.odom_pose)
        if stack is None:
            with self._lock:
                self._note = f"waiting for the stack's pose on {self.stack_topic}"
            return False
        before, alone = self.dog.state, self._search is None
        cpu = time.process_time()  # the process's: Numba's kernels run in threads of their own
        try:
            step = self.dog.step(scan, stack, scan.odom_pose, scan.stamp, search=False,
                                 in_flight=self._search is not None)
        except LocalizerError as err:
            with self._lock:
                self._note = format_error(err)
            return False
        cpu = time.process_time() - cpu
        if step.request is not None and self._search is None:
            self._search = (step.request, self._pool.submit(self.dog.search, step.request))
            with self._lock:
                self._counts["searches"] += 1
        with self._lock:
            self._steps.append(step)
            self._last = step
            self._counts["steps"] += 1
            if step.scored:
                self._counts["scored"] += 1
                self._last_scan = scan
            if step.scored and alone:  # no search in flight: the CPU is the step's own
                self._counts["timed"] += 1
                self._cpu_scored += cpu
            if self._note.startswith(("waiting for the stack", "watch:")):
                self._note = ""
        if self.on_step is not None:
            self.on_step(step)
        return step.state != before

    def _collect(self) -> bool:
        """Resolve a finished search on this thread; propose (and auto-recover); whether the state changed."""
        generation = self.link.map_generation
        if generation != self._map_generation:
            self._map_generation = generation
            note = map_note(self.dog.prepared.grid, self.link.map(), self.map_name)
            with self._lock:
                self._map_note = note
        if self._search is None or not self._search[1].done():
            return False
        request, future = self._search
        self._search = None
        answer = future.result()
        before = self.dog.state
        proposal, what = self.dog.resolve(request, answer)
        self._log(f"search over {len(request.scans)} scan(s): {what}")
        if proposal is not None and isinstance(answer, Hypotheses) and answer.trusted:
            with self._lock:
                self._proposal = (proposal, answer.best, request)
            p = self.carried(proposal)
            self._log(f"proposal: x {p[0]:.3f} y {p[1]:.3f} yaw {math.degrees(p[2]):.1f}° ({proposal.reason})")
            if self.auto_recover:
                self._pool.submit(self._auto_publish)
        return self.dog.state != before

    def _auto_publish(self) -> None:
        result = self.send_proposal(wait_s=2.0, auto=True)
        self._log(result.text)

    def _log(self, line: str) -> None:
        if self.on_log is not None:
            self.on_log(line)

    def carried(self, proposal: Proposal) -> Pose:
        """``proposal`` carried to the last odometry received."""
        return proposal.carried_to(self.link.odometry() if proposal.odom_pose is not None else None)

    # ------------------------------------------------------------------ reporting
    def _report(self) -> None:
        view = self.view()
        if self._status is not None:
            pub, msg_type = self._status
            pub.publish(msg_type(data=json.dumps(view.to_dict(), allow_nan=False)))
        if self._diag is not None:
            from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

            pub, msg_type = self._diag
            msg = msg_type()
            msg.header.stamp = self.link.node.get_clock().now().to_msg()
            msg.status = [DiagnosticStatus(level=bytes([_LEVELS[view.state]]), name=DIAGNOSTIC_NAME,
                                           message=view.reason[:1000], hardware_id=self.link.node.get_name(),
                                           values=[KeyValue(key=k, value=v) for k, v in view.key_values()])]
            pub.publish(msg)

    # ------------------------------------------------------------------ caller side
    def view(self) -> WatchView:
        """The watchdog now (see `WatchView`)."""
        lim, dog = self.dog.limits, self.dog
        with self._lock:
            last, counts, proposal = self._last, dict(self._counts), self._proposal
            note = self._stack_note or self._note
            scan, map_text, cpu = self._last_scan, self._map_note, self._cpu_scored
        scored = [s for s in self._steps_copy() if s.scored]
        shown = scored[-1] if scored else last
        return WatchView(
            state=dog.state, reason=shown.reason if shown is not None else f"waiting for scans on "
            f"{self.link.config.scan_topic}", score=shown.score if shown is not None else math.nan,
            statistic=dog.statistic, threshold=lim.threshold, doubtful_level=dog.doubtful_level,
            false_alarms_per_hour=lim.false_alarms_per_hour, rate_hz=lim.rate_hz, pose_source=self.pose_source,
            map_note=map_text, stack_pose=shown.stack_pose if shown is not None else None, scan=scan,
            proposal=None if proposal is None else proposal[0],
            proposal_now=None if proposal is None else self.carried(proposal[0]),
            proposal_search=None if proposal is None else proposal[2], searching=self._search is not None,
            steps=counts["steps"], scored=counts["scored"], searches=counts["searches"],
            published=counts["published"], note=note,
            cpu_per_scored_s=cpu / counts["timed"] if counts["timed"] else math.nan)

    def _steps_copy(self) -> list[WatchStep]:
        with self._lock:
            return list(self._steps)

    def steps(self, n: int | None = None) -> list[WatchStep]:
        """The last ``n`` steps (all kept when ``None``)."""
        kept = self._steps_copy()
        return kept if n is None else kept[-n:]

    def send_proposal(self, wait_s: float = 2.0, auto: bool = False) -> PublishResult:
        """Publish the proposal, carried to the odometry now, once on ``/initialpose`` (the one way).

        ``auto`` (``--auto-recover``): not within a hold-off of the last publish, and said so.
        """
        with self._lock:
            proposal = self._proposal
            since = time.monotonic() - self._last_publish
        if proposal is None:
            return PublishResult(False, 0, "No proposal to send: the watchdog has not proposed a pose.")
        if self.dog.state == "tracking":
            return PublishResult(False, 0, "Not published: the stack's pose fits the map again since the proposal "
                                           "(someone set it, or it recovered); nothing to correct.")
        if auto and since < self.dog.config.hold_off_s:
            return PublishResult(False, 0, f"Not published: held off ({self.dog.config.hold_off_s:g} s after the "
                                           "last publish).")
        candidate = dataclasses.replace(proposal[1], pose=self.carried(proposal[0]))
        try:
            result = self.link.send_pose(candidate, self.dog.prepared.grid.frame_id, wait_s=wait_s)
        except LocalizerError as err:
            return PublishResult(False, 0, f"Not published: {format_error(err)}")
        if result.sent:
            with self._lock:
                self._last_publish = time.monotonic()
                self._counts["published"] += 1
        return dataclasses.replace(result, text=f"--auto-recover: {result.text}") if auto else result

    def close(self) -> None:
        """Stop the watch thread and the search worker (the node stays with its owner)."""
        self._stop.set()
        self._thread.join(timeout=5.0)
        self._pool.shutdown(wait=False, cancel_futures=True)
