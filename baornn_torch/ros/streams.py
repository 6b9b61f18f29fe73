"""The points a node follows from the bus: the streamed tip reference and port (``ros.reference=topic``,
``ros.port=topic``), each checked as it arrives, and the tip reference followed at a bounded speed."""

from __future__ import annotations

import math
import time

import numpy as np
import torch
from omegaconf import DictConfig

from ..rollout import Recorder
from .messages import PointStamped


class PointStream:
    """A point streamed on a PointStamped topic (the tip reference or the port), checked: a non-finite
    point, one in another frame, an older stamp, or one out of the tool's reach from the port is one log
    line and is dropped."""

    def __init__(self, bus, topic: str, what: str, frame_id: str, check, log) -> None:
        self.reader = bus.reader(topic, PointStamped, "sensor_data")
        self.topic, self.what, self.frame_id, self.check, self.log = topic, what, frame_id, check, log
        self.newest: np.ndarray | None = None
        self.last_stamp = -math.inf
        self.received = 0
        self.rejected = 0

    def poll(self) -> None:
        """Take every point waiting; keep the newest good one, drop (with a line) the others."""
        for msg in self.reader.take(64):
            if not isinstance(msg, PointStamped):
                continue
            point = np.array([msg.point.x, msg.point.y, msg.point.z], dtype=np.float64)
            stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            reason = None
            if not np.isfinite(point).all():
                reason = f"non-finite point {point.tolist()}"
            elif msg.header.frame_id not in ("", self.frame_id):
                reason = f"frame {msg.header.frame_id!r}, not ros.frame_id {self.frame_id!r}"
            elif stamp < self.last_stamp:
                reason = f"stamp {stamp:.6f} s is older than the last one, {self.last_stamp:.6f} s"
            else:
                reason = self.check(point)
            if reason is not None:
                self.rejected += 1
                self.log(self.topic, f"dropped a {self.what} on {self.topic}: {reason}")
                continue
            self.newest, self.last_stamp = point, stamp
            self.received += 1


class StreamedPath:
    """The recorder's x_r (and P_rcm) filled from the topics before each step reads them (the closed loop's
    ``stream`` hook): from step k on, every entry is the point followed, so the look-ahead reads it too.

    The tip reference is followed at a bounded speed: each step the point followed moves towards the newest
    streamed point by at most ``max_tip_speed`` · ``dt``, however far that point jumped (a late start, a
    teleoperator's clutch, a dropped and restored stream). The controller keeps the tool through the port
    on a path it can follow; an unbounded jump would ask it to swing the shaft across the incision in one
    period. The port is taken as streamed."""

    def __init__(self, reference: PointStream | None, port: PointStream | None, max_tip_speed: float = math.inf, dt: float = 1.0) -> None:
        self.reference, self.port = reference, port
        self.max_step = max_tip_speed * dt  # [m] the most the point followed moves in one step
        self.followed: np.ndarray | None = None  # the tip reference the controller is given
        self.limited_steps = 0  # steps at which the point followed was held back by max_tip_speed
        self.largest_lag = 0.0  # [m] the farthest the point followed has been behind the newest streamed point

    def follow(self, newest: np.ndarray) -> np.ndarray:
        """The point followed this step: ``newest`` where it is within one step's reach, else that reach
        along the straight line towards it."""
        if self.followed is None:
            self.followed = newest.copy()
            return self.followed
        gap = newest - self.followed
        distance = float(np.linalg.norm(gap))
        if distance > self.max_step:
            self.followed = self.followed + gap * (self.max_step / distance)
            self.limited_steps += 1
            self.largest_lag = max(self.largest_lag, distance)
        else:
            self.followed = newest.copy()
        return self.followed

    def fill(self, recorder: Recorder, k: int) -> None:
        """Write the points followed into the recorder's buffers from step ``k`` on."""
        buffers = recorder.buffers
        for stream, name in ((self.reference, "reference"), (self.port, "rcm_point")):
            if stream is None:
                continue
            stream.poll()
            point = self.follow(stream.newest) if stream is self.reference else stream.newest
            buffers[name][k:] = torch.as_tensor(point, dtype=buffers[name].dtype, device=buffers[name].device)

    def summary(self) -> dict:
        """metrics.json's figures of the streams: points received and dropped, and the speed bound's work."""
        figures = {}
        for name, part in (("reference", self.reference), ("port", self.port)):
            if part is not None:
                figures[f"{name}_points_received"], figures[f"{name}_points_rejected"] = part.received, part.rejected
        if self.reference is not None:
            figures["reference_speed_limited_steps"] = self.limited_steps
            figures["reference_largest_lag_mm"] = self.largest_lag * 1e3
        return figures

    def wait_first(self, stop, say) -> None:
        """Wait (saying so once, through ``say``) until each stream has given a good point."""
        for stream in (self.reference, self.port):
            if stream is None:
                continue
            said = False
            while stream.newest is None:
                stream.poll()
                if stop():
                    raise KeyboardInterrupt
                if not said:
                    say(f"waiting for the first {stream.what} on {stream.topic}")
                    said = True
                time.sleep(0.01)


def streams(bus, cfg: DictConfig, experiment, log) -> StreamedPath | None:
    """The streamed reference and port, where ``ros.reference`` or ``ros.port`` is ``topic``."""
    ros, reach = cfg.ros, float(cfg.scene.tip_length)
    port0 = experiment.rcm_point.detach().cpu().double().numpy()
    port_stream = None
    if ros.port == "topic":
        port_stream = PointStream(
            bus, ros.port_topic, "port (P_rcm)", ros.frame_id,
            lambda p: None if np.linalg.norm(p - port0) <= cfg.scene.incision_radius * 20 else
            f"{np.linalg.norm(p - port0) * 1e3:.1f} mm from scene.rcm_point, more than 20 incision radii",
            log,
        )  # fmt: skip

    def within_reach(point):
        port = port0 if port_stream is None or port_stream.newest is None else port_stream.newest
        distance = float(np.linalg.norm(point - port))
        return None if distance < reach else f"{distance * 1e3:.1f} mm from the port, beyond the tool's {reach * 1e3:g} mm (out of reach)"

    reference = (
        PointStream(bus, ros.reference_topic, "tip reference", ros.frame_id, within_reach, log) if ros.reference == "topic" else None
    )
    if reference is None and port_stream is None:
        return None
    return StreamedPath(reference, port_stream, float(ros.max_tip_speed), float(cfg.dt))
