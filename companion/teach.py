"""``ibvs-companion teach``: record the desired features ``s*`` from the current camera view.

Subscribes to the camera on Zenoh, keeps ``frames`` frames that show exactly
the configured landmark count, and writes a ``[target]`` table (``s_star``,
``z_star_m``, ``a_star``: the mean area of those frames) that
``[target] file`` or ``--target`` then flies to.
"""

from __future__ import annotations

import logging
import threading
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from companion.config import CompanionConfig
from ibvs_common.image_wire import FrameError
from ibvs_common.logs import log_event
from companion.moments import DegeneratePointSet, Moments, features_from_moments
from ibvs_common.ros2_node import Ros2Node
from companion.vision import Intrinsics, PointMeasurement, extractor_for
from ibvs_common.zenoh_session import open_session

__all__ = ["teach"]

log = logging.getLogger("ibvs_companion")


def teach(config: CompanionConfig, out: Path, frames: int, timeout_s: float) -> int:
    """Record ``s*`` from the current view (mean over ``frames`` valid frames) into ``out`` (TOML).
    Returns 0, or 4 when fewer valid frames than asked arrived within ``timeout_s``."""
    c = config
    intrinsics = Intrinsics(c.camera.fx_px, c.camera.fy_px, c.camera.cx_px, c.camera.cy_px, c.camera.distortion,
                            c.camera.distortion_model)
    extractor = extractor_for(intrinsics, c.detection)
    stream = c.zenoh.camera_stream
    views: list[Moments] = []
    done = threading.Event()

    def on_frame(sample):
        if done.is_set():
            return
        try:
            frame = stream.decode(sample.payload.to_bytes())
            result = extractor.measure(frame.image, frame.stamp_ns)
            if isinstance(result, PointMeasurement):
                views.append(Moments.from_points(result.points))
        except (FrameError, DegeneratePointSet, ValueError):
            return
        if len(views) >= frames:
            done.set()

    with open_session(c.zenoh.mode, c.zenoh.listen, c.zenoh.connect, c.zenoh.config_file) as session:
        if stream.encoding == "ros2":
            node = Ros2Node(session, "ibvs_companion_teach", domain_id=stream.domain_id)
            node.subscribe(stream.image, stream.image_type, on_frame)
        else:
            session.declare_subscriber(stream.image, on_frame)
        done.wait(timeout_s)
    if len(views) < frames:
        log_event(log, "teach_failed", logging.ERROR, reason=f"{len(views)} valid frames of {frames} in {timeout_s:g} s")
        return 4
    views = views[:frames]
    a_star = float(np.mean([m.a for m in views]))
    s_star = np.mean([features_from_moments(m, c.target.z_star_m, a_star) for m in views], axis=0)
    stamp = datetime.now(timezone.utc).isoformat(timespec="seconds")
    out.write_text(
        f"# taught by ibvs-companion teach at {stamp} from {frames} frames of {stream.image}\n"
        "[target]\n"
        f"s_star = [{', '.join(f'{v:.9g}' for v in s_star)}]\n"
        f"z_star_m = {c.target.z_star_m:.9g}\n"
        f"a_star = {a_star:.9g}\n"
    )
    log_event(log, "taught", out=str(out), s_star=list(np.round(s_star, 6)), a_star=round(a_star, 6))
    return 0
