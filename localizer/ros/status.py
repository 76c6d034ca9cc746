"""What the ``globloc`` node knows about the ROS graph, and what to tell a user when nothing arrives.

`RosStatus` is a plain snapshot (no rclpy), so that the hints are tested without a graph
and the CLI and the page word them alike. `hints` points to the likely cause when the
map or the scans do not come: a wrong ``ROS_DOMAIN_ID`` (no other node visible), no
map_server (nobody publishes ``/map``), a QoS mismatch (a publisher that does not offer
what the subscription asks), a stopped lidar.
"""

from __future__ import annotations

from dataclasses import dataclass

#: Seconds without a map or scan before a hint about it is shown.
PATIENCE_S = 3.0
#: A scan older than this is stale.
STALE_S = 2.0


@dataclass(frozen=True)
class PublishResult:
    """What **Send to robot** did: whether it published, to how many subscribers, in words."""

    sent: bool
    subscribers: int
    text: str


@dataclass(frozen=True)
class RosStatus:
    """A snapshot of the node's view of the graph (see `localizer.ros.node.RosLink.status`).

    ``publishers`` maps the map and scan topics to ``(node, reliability, durability)`` of
    each publisher; ``topics`` is every topic in the graph with its types; ``nodes`` the
    other nodes seen.
    """

    domain_id: int
    topics: tuple[tuple[str, tuple[str, ...]], ...]
    nodes: tuple[str, ...]
    map_topic: str
    scan_topic: str
    map_shape: tuple[int, int] | None
    map_resolution: float | None
    map_frame: str | None
    map_error: str
    scans_kept: int
    scan_age_s: float | None
    scan_rate_hz: float | None
    scan_error: str
    tf_static: str
    waited_s: float
    publishers: dict[str, tuple[tuple[str, str, str], ...]]
    published: int = 0
    hints: tuple[str, ...] = ()

    def topics_of(self, type_name: str) -> list[str]:
        """Topics of ``type_name`` (``sensor_msgs/msg/LaserScan``) in the graph."""
        return sorted(name for name, types in self.topics if type_name in types)

    def lines(self) -> list[str]:
        """The status as short plain lines (the CLI prints them; the page shows them)."""
        out = [f"ROS domain {self.domain_id}; {len(self.nodes)} other node(s) visible"]
        if self.map_shape is not None:
            rows, cols = self.map_shape
            out.append(f"map on {self.map_topic}: {cols} x {rows} cells at {self.map_resolution:g} m, "
                       f"frame {self.map_frame}")
        else:
            out.append(f"map on {self.map_topic}: none yet")
        if self.scan_age_s is not None:
            rate = f", {self.scan_rate_hz:.1f} Hz" if self.scan_rate_hz is not None else ""
            out.append(f"scans on {self.scan_topic}: {self.scans_kept} kept, last {self.scan_age_s:.1f} s ago{rate}")
        else:
            out.append(f"scans on {self.scan_topic}: none yet")
        out.append(f"/tf_static: {self.tf_static}")
        seen = [name for name, _ in self.topics]
        out.append("topics seen: " + (", ".join(seen[:12]) + (" ..." if len(seen) > 12 else "") if seen else "none"))
        return out


def _qos_hint(topic: str, pubs: tuple[tuple[str, str, str], ...], want_latched: bool) -> str:
    best_effort = [n for n, rel, _ in pubs if rel == "best_effort"]
    volatile = [n for n, _, dur in pubs if dur == "volatile"]
    if want_latched and best_effort:
        return (f"{topic} is published best effort by {', '.join(best_effort)}, but a map needs reliable "
                "delivery: a QoS mismatch. Publish it reliable, transient local (as map_server does).")
    if want_latched and volatile:
        return (f"{topic} is published volatile by {', '.join(volatile)}: globloc gets the map only when it is "
                "published again. map_server publishes transient local; a QoS mismatch otherwise.")
    return (f"{topic} has {len(pubs)} publisher(s) but nothing arrived: a QoS mismatch, or the publisher "
            "has not published yet.")


def hints(s: RosStatus) -> tuple[str, ...]:
    """Plain hints for what is missing, most likely cause first (empty when all is well)."""
    out: list[str] = []
    waited = s.waited_s >= PATIENCE_S
    if waited and not s.nodes:
        out.append(f"No other ROS 2 node is visible on domain {s.domain_id}. Is ROS_DOMAIN_ID the robot's "
                   "(run `echo $ROS_DOMAIN_ID` there)? Are ROS_AUTOMATIC_DISCOVERY_RANGE / ROS_LOCALHOST_ONLY "
                   "limiting discovery, or is this machine off the robot's network?")
    if s.map_error:
        out.append(f"The map could not be used: {s.map_error}")
    elif s.map_shape is None and waited and s.nodes:
        pubs = s.publishers.get(s.map_topic, ())
        if not pubs:
            grids = s.topics_of("nav_msgs/msg/OccupancyGrid")
            other = f" OccupancyGrid topics seen: {', '.join(grids)} (pick one with --map-topic)." if grids else ""
            out.append(f"Nobody publishes {s.map_topic}: is map_server running (nav2's map_server with your map "
                       f"YAML, or a SLAM node)?{other}")
        else:
            out.append(_qos_hint(s.map_topic, pubs, want_latched=True))
    if s.scan_error:
        out.append(f"Scans could not be used: {s.scan_error}")
    elif s.scan_age_s is None and waited and s.nodes:
        pubs = s.publishers.get(s.scan_topic, ())
        if not pubs:
            scans = s.topics_of("sensor_msgs/msg/LaserScan") + s.topics_of("sensor_msgs/msg/PointCloud2")
            other = f" Scan topics seen: {', '.join(scans)} (pick one with --scan-topic)." if scans else ""
            out.append(f"Nobody publishes {s.scan_topic}: is the lidar driver running?{other}")
        else:
            out.append(_qos_hint(s.scan_topic, pubs, want_latched=False))
    elif s.scan_age_s is not None and s.scan_age_s > STALE_S:
        out.append(f"The last scan is {s.scan_age_s:.0f} s old: has the lidar stopped?")
    return tuple(out)
