"""A separate Zenoh process: subscribe to a plant's camera, count frames, detect the landmarks.

usage: frame_subscriber.py CONNECT_ENDPOINT NAMESPACE ENCODING SECONDS [ZENOH_CONFIG_FILE]
Prints one JSON object: wall and sim frame rates, bad frames, camera info, and
the blob centroids (px) of the last frame. ENCODING ros2: the plant's default ROS 2 camera
(/camera/image_raw and /camera/camera_info over rmw_zenoh, any type hash).
"""

import json
import sys
import threading
import time

from ibvs_common import ros2_wire
from ibvs_common.camera_stream import CameraStream
from companion.detection import BlobDetector
from ibvs_common.image_wire import FrameError
from ibvs_common.ros2_node import subscription_key
from ibvs_common.zenoh_session import open_session


def main() -> int:
    endpoint, ns, encoding, seconds = sys.argv[1], sys.argv[2], sys.argv[3], float(sys.argv[4])
    zenoh_config = sys.argv[5] if len(sys.argv) > 5 else ""
    frames, bad, info = [], [0], {}
    lock = threading.Lock()
    stream = CameraStream.of_ros2_topic("/camera/image_raw") if encoding == "ros2" else CameraStream.of_namespace(ns, encoding)
    image_key, info_key = stream.image, stream.info
    if encoding == "ros2":
        image_key = subscription_key(0, stream.image, stream.image_type)
        info_key = subscription_key(0, stream.info, ros2_wire.CAMERA_INFO)

    def on_image(sample):
        try:
            frame = stream.decode(sample.payload.to_bytes())
        except FrameError:
            bad[0] += 1
            return
        with lock:
            frames.append((time.monotonic(), frame))

    def on_info(sample):
        try:
            info.update(stream.decode_info(sample.payload.to_bytes()).__dict__)
        except FrameError:
            bad[0] += 1

    with open_session("peer", connect=[endpoint], config_file=zenoh_config) as session:
        session.declare_subscriber(image_key, on_image)
        session.declare_subscriber(info_key, on_info)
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
        "info": {**info, "d": list(info.get("d", ()))}, "centroids_px": centroids.tolist(),
    }))
    return 0


if __name__ == "__main__":
    sys.exit(main())
