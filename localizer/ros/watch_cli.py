"""``globloc watch --ros``: the watchdog on a live robot, its timeline on stdout (`localizer.watch_cli`).

It starts the node (the ``--ros`` flags of `localizer.ros.cli`), watches with a
`localizer.ros.watch.WatchLink` until Ctrl-C or ``--duration``, and prints each change of
state, each search's outcome, each proposal and each publish as the replay prints its
timeline; a bad message on a topic is one line, and the watch goes on. It publishes on
``/initialpose`` only with ``--auto-recover``.
"""

from __future__ import annotations

import argparse
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from ..errors import one_line
from ..watch import Watchdog, WatchStep

if TYPE_CHECKING:
    from .node import RosLink
    from .watch import WatchLink


def watch_live(args: argparse.Namespace, dog: Watchdog) -> int:
    """Watch the robot of the ``--ros`` flags with ``dog``; the summary on stop."""
    from ..cli import _OUT
    from ..watch_cli import thresholds_line, timeline_line
    from .cli import start_link
    from .watch import WatchLink

    duration = args.duration  # checked by the caller
    start = time.monotonic()
    out = threading.Lock()
    seen: dict[str, Any] = {"state": "tracking", "lost": 0, "proposals": 0}

    def say(line: str) -> None:
        with out:
            _OUT.print(line)
            _OUT.flush()

    def on_step(step: WatchStep) -> None:
        if step.state != seen["state"]:
            seen["lost"] += step.state == "lost"
            seen["state"] = step.state
            say(timeline_line(time.monotonic() - start, step))

    def on_log(line: str) -> None:
        if line.startswith("proposal: "):
            seen["proposals"] += 1
            say(f"{time.monotonic() - start:9.2f} s  {line}")
        else:
            say(f"{time.monotonic() - start:9.2f} s  {'':9s} {line}")

    link = start_link(args)
    watch = None
    try:
        watch = WatchLink(link, dog, str(args.map), auto_recover=args.auto_recover, stack_topic=args.amcl_topic,
                          on_step=on_step, on_log=on_log)
        view = watch.view()
        say(f"watching {link.config.scan_topic} on ROS domain {link.domain_id}; the stack's pose: {view.pose_source}")
        say(thresholds_line(dog))
        say(f"--auto-recover: a trusted proposal is published on {link.config.pose_topic}, at most once per "
            f"{dog.config.hold_off_s:g} s" if args.auto_recover else
            f"nothing is published on {link.config.pose_topic} (add --auto-recover, or click the proposal in "
            "globloc serve --ros)")
        _follow(watch, link, say, start, duration)
    except KeyboardInterrupt:
        pass
    finally:
        if watch is not None:
            watch.close()
        link.close()
    if watch is not None:
        view = watch.view()
        cpu = f"{1000.0 * view.cpu_per_scored_s:.1f} ms CPU" if view.scored else "no CPU"
        say(f"{view.steps} scans ({view.scored} scored, {cpu} a scored scan; {view.searches} searches): turned lost "
            f"{seen['lost']} times, {seen['proposals']} proposals, {view.published} published; last state "
            f"{view.state}")
    return 0


def _follow(watch: WatchLink, link: RosLink, say: Callable[[str], None], start: float,
            duration: float | None) -> None:
    """Until ``duration``: say each new note (a bad message, a missing publisher) in one line."""
    said: set[str] = set()
    while duration is None or time.monotonic() - start < duration:
        time.sleep(0.2)
        view = watch.view()
        status = link.status()
        for note in (view.note, status.scan_error, view.map_note):
            if note and note not in said and not note.startswith("waiting for the stack"):
                said.add(note)
                say(f"{time.monotonic() - start:9.2f} s  {'':9s} note: {one_line(note)}")
