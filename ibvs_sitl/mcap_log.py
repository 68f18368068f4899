"""A run as a ROS 2 bag in MCAP storage: what Foxglove, PlotJuggler and ``ros2 bag`` open.

``write_bag(folder / "bag", ...)`` writes a rosbag2 folder (``metadata.yaml``
and ``bag_0.mcap``) with ROS 2 (Humble) message types, serialized by rosbags.
Stamps are sim time (s since the plant started, as under ``use_sim_time``);
frames follow REP 103: ``map`` is world ENU, ``base_link`` body FLU.

=========================  ================================  ==============================================
topic                      type                              content
=========================  ================================  ==============================================
``/truth/odometry``        nav_msgs/msg/Odometry             ground truth at 100 Hz: pose in ``map``, twist
                                                             in ``base_link`` (linear m/s, angular rad/s)
``/fcu/setpoint``          geometry_msgs/msg/WrenchStamped   every control step: the thrust (N, force.z)
                                                             and body torque (N m, FLU) the flight
                                                             controller commanded from the setpoint
``/companion/features``    std_msgs/msg/Float64MultiArray    every frame the companion used:
                                                             [x_n, y_n, a_n, alpha] (eq. 37-40)
``/companion/points``      geometry_msgs/msg/PolygonStamped  the landmarks it found, normalized image
                                                             coordinates (x, y, 1) of the camera frame
``/camera/image/compressed`` sensor_msgs/msg/CompressedImage  every camera frame, JPEG (quality 90;
                                                             for viewing, the features are exact)
``/camera/camera_info``    sensor_msgs/msg/CameraInfo        the intrinsics, once
=========================  ================================  ==============================================
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

__all__ = ["write_bag", "TOPICS"]

TOPICS = {
    "/truth/odometry": "nav_msgs/msg/Odometry",
    "/fcu/setpoint": "geometry_msgs/msg/WrenchStamped",
    "/companion/features": "std_msgs/msg/Float64MultiArray",
    "/companion/points": "geometry_msgs/msg/PolygonStamped",
    "/camera/image/compressed": "sensor_msgs/msg/CompressedImage",
    "/camera/camera_info": "sensor_msgs/msg/CameraInfo",
}
_ODOMETRY_RATE_HZ = 100.0


def _rotate_to_body(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R(q)^T v for (n, 4) quaternions (w, x, y, z) and (n, 3) vectors."""
    w, x, y, z = q.T
    r = np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)
    return np.einsum("nji,nj->ni", r, v)


def write_bag(path: Path, steps: dict[str, np.ndarray], features: list[dict], frames: list[tuple[int, np.ndarray]],
              camera: dict) -> Path:
    """Write the bag folder ``path`` (must not exist). ``steps``: :func:`sitl_plant.step_record.columns`
    of the run; ``features``: the companion's feature samples (``stamp_ns``, ``s``, ``points``);
    ``frames``: (stamp ns, mono8 image); ``camera``: width, height, fx, fy, cx, cy (px)."""
    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    Vector3, Point, Point32, Quaternion = (T[f"geometry_msgs/msg/{n}"] for n in ("Vector3", "Point", "Point32", "Quaternion"))

    def header(stamp_ns: int, frame_id: str):
        return Header(stamp=Time(sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000)), frame_id=frame_id)

    with Writer(path, version=8, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = {topic: writer.add_connection(topic, kind, typestore=ts) for topic, kind in TOPICS.items()}

        def put(topic: str, stamp_ns: int, msg) -> None:
            writer.write(conn[topic], stamp_ns, ts.serialize_cdr(msg, TOPICS[topic]))

        stamps = [int(v) for v in np.round(steps["time_s"] * 1e9)]
        if len(stamps) > 1:
            every = max(1, round(1.0 / (_ODOMETRY_RATE_HZ * (steps["time_s"][1] - steps["time_s"][0]))))
        else:
            every = 1
        q, v_body = steps["quat_enu_flu"], _rotate_to_body(steps["quat_enu_flu"], steps["velocity_enu_m_s"])
        zeros36 = np.zeros(36)
        for i in range(0, len(stamps), every):
            p, w = steps["position_enu_m"][i], steps["omega_flu_rad_s"][i]
            pose = T["geometry_msgs/msg/PoseWithCovariance"](
                pose=T["geometry_msgs/msg/Pose"](position=Point(x=p[0], y=p[1], z=p[2]),
                                                 orientation=Quaternion(x=q[i, 1], y=q[i, 2], z=q[i, 3], w=q[i, 0])),
                covariance=zeros36)
            twist = T["geometry_msgs/msg/TwistWithCovariance"](
                twist=T["geometry_msgs/msg/Twist"](linear=Vector3(x=v_body[i, 0], y=v_body[i, 1], z=v_body[i, 2]),
                                                   angular=Vector3(x=w[0], y=w[1], z=w[2])),
                covariance=zeros36)
            put("/truth/odometry", stamps[i], T["nav_msgs/msg/Odometry"](header=header(stamps[i], "map"), child_frame_id="base_link",
                                                                         pose=pose, twist=twist))
        for i, stamp in enumerate(stamps):
            tau = steps["commanded_torque_flu_nm"][i]
            wrench = T["geometry_msgs/msg/Wrench"](force=Vector3(x=0.0, y=0.0, z=steps["commanded_thrust_n"][i]),
                                                   torque=Vector3(x=tau[0], y=tau[1], z=tau[2]))
            put("/fcu/setpoint", stamp, T["geometry_msgs/msg/WrenchStamped"](header=header(stamp, "base_link"), wrench=wrench))
        layout = T["std_msgs/msg/MultiArrayLayout"](
            dim=[T["std_msgs/msg/MultiArrayDimension"](label="x_n,y_n,a_n,alpha", size=4, stride=4)], data_offset=0)
        for f in features:
            if "s" not in f:
                continue
            stamp = int(f["stamp_ns"])
            put("/companion/features", stamp, T["std_msgs/msg/Float64MultiArray"](layout=layout, data=np.asarray(f["s"], dtype=np.float64)))
            polygon = T["geometry_msgs/msg/Polygon"](points=[Point32(x=float(x), y=float(y), z=1.0) for x, y in f["points"]])
            put("/companion/points", stamp, T["geometry_msgs/msg/PolygonStamped"](header=header(stamp, "camera"), polygon=polygon))
        info = T["sensor_msgs/msg/CameraInfo"](
            header=header(frames[0][0] if frames else 0, "camera"), height=camera["height"], width=camera["width"],
            distortion_model="plumb_bob", d=np.zeros(5),
            k=np.array([camera["fx"], 0, camera["cx"], 0, camera["fy"], camera["cy"], 0, 0, 1], dtype=np.float64),
            r=np.eye(3).ravel(),
            p=np.array([camera["fx"], 0, camera["cx"], 0, 0, camera["fy"], camera["cy"], 0, 0, 0, 1, 0], dtype=np.float64),
            binning_x=0, binning_y=0, roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))
        put("/camera/camera_info", frames[0][0] if frames else 0, info)
        for stamp, image in frames:
            ok, jpeg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 90])
            put("/camera/image/compressed", stamp, T["sensor_msgs/msg/CompressedImage"](
                header=header(stamp, "camera"), format="jpeg", data=np.frombuffer(jpeg.tobytes(), dtype=np.uint8)))
    return path
