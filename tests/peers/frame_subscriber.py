"""A separate Zenoh process: subscribe to a plant's camera, count frames, detect the landmarks.

usage: frame_subscriber.py CONNECT_ENDPOINT NAMESPACE ENCODING SECONDS [ZENOH_CONFIG_FILE]
Prints one JSON object: wall and sim frame rates, bad frames, camera info, and
the blob centroids (px) of the last frame.
"""

import json
import sys
import threading
import time

from companion import topics
from companion.detection import BlobDetector
from companion.image_wire import CameraInfo, FrameError, decode_frame
from companion.zenoh_session import open_session


def main() -> int:
    endpoint, ns, encoding, seconds = sys.argv[1], sys.argv[2], sys.argv[3], float(sys.argv[4])
    zenoh_config = sys.argv[5] if len(sys.argv) > 5 else ""
    frames, bad, info = [], [0], {}
    lock = threading.Lock()

    def on_image(sample):
        try:
            frame = decode_frame(sample.payload.to_bytes(), encoding)
        except FrameError:
            bad[0] += 1
            return
        with lock:
            frames.append((time.monotonic(), frame))

    def on_info(sample):
        info.update(json.loads(sample.payload.to_bytes()))

    with open_session("peer", connect=[endpoint], config_file=zenoh_config) as session:
        session.declare_subscriber(topics.camera_image(ns), on_image)
        session.declare_subscriber(topics.camera_info(ns), on_info)
        deadline = time.monotonic() + 20.0
        while not frames and time.monotonic() < deadline:
            time.sleep(0.01)
        with lock:
            frames.clear()
        time.sleep(seconds)
        with lock:
            got = list(frames)
    if len(got) < 2:
        print(json.dumps({"error": "no frames"}))
        return 1
    wall = got[-1][0] - got[0][0]
    sim = (got[-1][1].stamp_ns - got[0][1].stamp_ns) * 1e-9
    centroids = BlobDetector().detect(got[-1][1].image)
    print(json.dumps({
        "rate_hz": (len(got) - 1) / wall, "sim_rate_hz": (len(got) - 1) / sim, "bad_frames": bad[0],
        "info": CameraInfo.from_json(json.dumps(info).encode()).__dict__ if info else {}, "centroids_px": centroids.tolist(),
    }))
    return 0


if __name__ == "__main__":
    sys.exit(main())
