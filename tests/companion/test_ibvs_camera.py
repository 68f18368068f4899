"""``ibvs-camera`` as a process publishing a video file and an image folder, read by the companion's
own frame and camera-info callbacks on a real Zenoh session.

The frames are rendered views of the landmarks along a Case 1 trajectory, so each frame's truth is
the projection of the landmark centres. The video is written with OpenCV (FFV1, lossless); the
folder holds the same views with a synthetic plumb-bob distortion applied, and its ROS-format
calibration carries that distortion, which the companion must undo.
"""

import dataclasses
import sys
import threading
import time

import cv2
import numpy as np
import pytest

from ibvs_common import ros2_wire
from companion.calibration import CalibrationError, load_calibration
from ibvs_common.camera_stream import CameraStream
from companion.config import load_companion_config
from companion.daemon import Companion
from ibvs_common.image_wire import camera_info_from_ros
from ibvs_common.zenoh_session import open_session
from ibvs_sitl.closed_loop import simulate
from sitl_plant.render import Renderer
from tests.processes import free_tcp_port, running

pytestmark = pytest.mark.process

FRAMES = 16
DISTORTION = (-0.22, 0.06, 0.0015, -0.001, 0.0)


@pytest.fixture(scope="module")
def views():
    """(mono8 images, truth pixels (FRAMES, N, 2), camera) along the first 8 s of Case 1."""
    from ibvs_sitl.case import load_case
    from tests.conftest import CASES

    case = load_case(CASES / "case1.toml")
    case = dataclasses.replace(case, info=dataclasses.replace(case.info, duration_s=8.0))
    traj = simulate(case)
    renderer = Renderer(case.camera, case.landmarks.array)
    rows = np.linspace(0, len(traj.time_s) - 1, FRAMES).astype(int)
    images = [renderer.render(traj.position_m[i], traj.quat[i]) for i in rows]
    truth = [case.camera.to_pixels(case.camera.normalized(case.landmarks.array, traj.position_m[i], traj.quat[i])) for i in rows]
    return images, np.array(truth), case.camera


def _k(camera) -> np.ndarray:
    return np.array([[camera.fx_px, 0, camera.cx_px], [0, camera.fy_px, camera.cy_px], [0, 0, 1.0]])


def _distorted(image: np.ndarray, camera) -> np.ndarray:
    """``image`` as seen through a lens with :data:`DISTORTION`: each output pixel samples the
    ideal image where its undistorted position falls."""
    h, w = image.shape
    grid = np.stack(np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64)), axis=-1).reshape(-1, 1, 2)
    ideal = cv2.undistortPoints(grid, _k(camera), np.array(DISTORTION), R=None, P=_k(camera),
                                criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-9)).reshape(h, w, 2)
    return cv2.remap(image, ideal[..., 0].astype(np.float32), ideal[..., 1].astype(np.float32), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE)


def _write_opencv_calibration(path, camera, d=(0.0,) * 5) -> None:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", camera.width_px)
    fs.write("image_height", camera.height_px)
    fs.write("camera_matrix", _k(camera))
    fs.write("distortion_coefficients", np.array([d]))
    fs.release()


def _write_ros_calibration(path, camera, d) -> None:
    k = ", ".join(f"{v:.9g}" for v in _k(camera).reshape(-1))
    path.write_text(f"image_width: {camera.width_px}\nimage_height: {camera.height_px}\ncamera_name: downward\n"
                    f"camera_matrix:\n  rows: 3\n  cols: 3\n  data: [{k}]\ndistortion_model: plumb_bob\n"
                    f"distortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [{', '.join(map(str, d))}]\n"
                    "rectification_matrix:\n  rows: 3\n  cols: 3\n  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]\n")


def _companion_features(source, calibration, extra=()) -> dict[int, np.ndarray]:
    """Run ``ibvs-camera`` on ``source`` (looped, raw frames) and feed its frames and intrinsics to
    a :class:`Companion`'s callbacks; the undistorted normalized points of each frame index."""
    port = free_tcp_port()
    companion = Companion(load_companion_config(None, overrides={"camera": {"source": "topic"}}))
    stream = CameraStream.of_namespace("ibvs", "raw")
    points: dict[int, np.ndarray] = {}
    lock, done = threading.Lock(), threading.Event()

    def on_frame(sample):
        with lock:
            companion.on_frame(sample)
            latest, _, _ = companion.store.snapshot()
            seq = stream.decode(sample.payload.to_bytes()).seq
            if latest is not None and companion.extractor is not None:
                points.setdefault(seq % FRAMES, latest.points)
            if len(points) == FRAMES:
                done.set()

    with open_session("peer", listen=[f"tcp/127.0.0.1:{port}"]) as session:
        session.declare_subscriber(stream.info, companion.on_info)
        session.declare_subscriber(stream.image, on_frame)
        args = [sys.executable, "-m", "companion.camera_cli", str(source), "--calibration", str(calibration), "--loop",
                "--fps", "60", "--zenoh-connect", f"tcp/127.0.0.1:{port}", *extra]
        with running(args) as proc:
            done.wait(60)
            assert done.is_set(), (sorted(points), proc.output()[-2000:])
    return points


def _pixel_errors(points: dict[int, np.ndarray], truth: np.ndarray, camera) -> np.ndarray:
    """Distance (px) of each measured point to the nearest true one, every frame."""
    errors = []
    for i, measured in points.items():
        px = measured * [camera.fx_px, camera.fy_px] + [camera.cx_px, camera.cy_px]
        errors.append(np.linalg.norm(px[:, None, :] - truth[i][None, :, :], axis=2).min(axis=1))
    return np.concatenate(errors)


def test_a_video_file_of_a_case_1_flight_gives_the_rendered_truth(views, tmp_path):
    images, truth, camera = views
    video = tmp_path / "case1.mkv"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"FFV1"), 30, (camera.width_px, camera.height_px))
    assert writer.isOpened()
    for image in images:
        writer.write(cv2.cvtColor(image, cv2.COLOR_GRAY2BGR))
    writer.release()
    calibration = tmp_path / "camera.yaml"
    _write_opencv_calibration(calibration, camera)
    errors = _pixel_errors(_companion_features(video, calibration), truth, camera)
    print(f"video: point error median {np.median(errors):.3f} px, max {errors.max():.3f} px over {FRAMES} frames")
    assert errors.max() <= 0.5


def test_a_distorting_lens_is_undone_from_its_calibration(views, tmp_path):
    images, truth, camera = views
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, image in enumerate(images):
        cv2.imwrite(str(folder / f"frame_{i:03d}.png"), _distorted(image, camera))
    calibration = tmp_path / "ost.yaml"  # camera_calibration's file name
    _write_ros_calibration(calibration, camera, DISTORTION)
    errors = _pixel_errors(_companion_features(folder, calibration), truth, camera)
    print(f"distorted folder: point error median {np.median(errors):.3f} px, max {errors.max():.3f} px")
    assert errors.max() <= 0.5
    # the distortion matters: read as if the lens were ideal, the same frames are off by pixels
    _write_ros_calibration(calibration, camera, (0.0,) * 5)
    uncorrected = _pixel_errors(_companion_features(folder, calibration), truth, camera)
    print(f"ignoring the distortion: max {uncorrected.max():.2f} px")
    assert uncorrected.max() > 2.0


def test_ros2_output_is_an_rmw_zenoh_camera_with_its_camera_info(views, tmp_path):
    images, _, camera = views
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, image in enumerate(images[:3]):
        cv2.imwrite(str(folder / f"{i}.png"), cv2.cvtColor(image, cv2.COLOR_GRAY2BGR))
    calibration = tmp_path / "ost.yaml"
    _write_ros_calibration(calibration, camera, DISTORTION)
    stream = CameraStream.of_ros2_topic("/down/image_raw", ros2_format="bgr8")
    port = free_tcp_port()
    got = {"image": [], "info": []}
    with open_session("peer", listen=[f"tcp/127.0.0.1:{port}"]) as session:
        session.declare_subscriber("0/down/image_raw/**", lambda s: got["image"].append(s.payload.to_bytes()))
        session.declare_subscriber("0/down/camera_info/**", lambda s: got["info"].append(s.payload.to_bytes()))
        args = [sys.executable, "-m", "companion.camera_cli", str(folder), "--calibration", str(calibration), "--loop",
                "--encoding", "ros2", "--ros2-topic", "/down/image_raw", "--ros2-format", "bgr8",
                "--zenoh-connect", f"tcp/127.0.0.1:{port}"]
        with running(args) as proc:
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline and not (got["image"] and got["info"]):
                time.sleep(0.05)
            tokens = [str(r.ok.key_expr) for r in session.liveliness().get("@ros2_lv/0/**", timeout=5.0) if r.ok]
            assert got["image"] and got["info"], proc.output()[-2000:]
    frame = stream.decode(got["image"][0])
    assert any(np.array_equal(frame.image, image) for image in images[:3])
    info = camera_info_from_ros(got["info"][0])
    assert info.d == DISTORTION and (info.fx, info.cx) == (camera.fx_px, camera.cx_px)
    assert any("/MP/%/%/ibvs_camera/%down%image_raw/sensor_msgs::msg::dds_::Image_/" in t for t in tokens), tokens
    assert any(f"/MP/%/%/ibvs_camera/%down%camera_info/{ros2_wire.dds_type_name(ros2_wire.CAMERA_INFO)}/" in t for t in tokens)


def test_calibration_files_missing_their_matrix_are_refused_with_the_reason(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("image_width: 320\nimage_height: 240\n")
    with pytest.raises(CalibrationError, match="no camera_matrix"):
        load_calibration(bad)
    with pytest.raises(CalibrationError, match="does not exist"):
        load_calibration(tmp_path / "none.yaml")


CAMERA = [sys.executable, "-m", "companion.camera_cli"]


def test_an_image_file_over_the_pixel_budget_is_refused_without_decoding_it(tmp_path):
    import subprocess

    folder = tmp_path / "frames"
    folder.mkdir()
    cv2.imwrite(str(folder / "huge.png"), np.zeros((8192, 8192), np.uint8))  # 67 Mpx, 4x the budget
    started = time.monotonic()
    done = subprocess.run([*CAMERA, str(folder), "--count", "1", "--zenoh-listen", f"tcp/127.0.0.1:{free_tcp_port()}"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 3 and "pixel budget" in done.stderr and "Traceback" not in done.stderr, done.stderr
    assert time.monotonic() - started < 30


def test_sigterm_is_honoured_within_a_second_during_a_slow_frame_pace(views, tmp_path):
    import signal

    folder = tmp_path / "frames"
    folder.mkdir()
    cv2.imwrite(str(folder / "0000.png"), views[0][0])
    with running([*CAMERA, str(folder), "--loop", "--fps", "0.05", "--zenoh-listen", f"tcp/127.0.0.1:{free_tcp_port()}"]) as proc:
        time.sleep(3.0)  # well into the first 20 s sleep
        proc.popen.send_signal(signal.SIGTERM)
        started = time.monotonic()
        code = proc.popen.wait(5.0)
    assert code == 0 and time.monotonic() - started < 1.0


@pytest.mark.parametrize("args, says", [
    (["--fps", "nan"], "--fps: must be"), (["--fps", "-30"], "--fps: must be"), (["--count", "-5"], "--count: must be"),
    (["--jpeg-quality", "500"], "--jpeg-quality: must be"),
])
def test_bad_arguments_are_exit_2_with_the_reason(tmp_path, args, says):
    import subprocess

    done = subprocess.run([*CAMERA, str(tmp_path), *args], capture_output=True, text=True, timeout=30)
    assert done.returncode == 2 and says in done.stderr and "Traceback" not in done.stderr


@pytest.mark.parametrize("content", [
    b"%YAML:1.0\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n"
    b"   data: [ .nan, 0., 160., 0., 133., 120., 0., 0., 1. ]\nimage_width: 320\nimage_height: 240\n",
    bytes(range(256)) * 2,
])
def test_a_calibration_with_nan_or_random_bytes_is_exit_2_not_a_traceback(tmp_path, content):
    import subprocess

    calibration = tmp_path / "calibration.yaml"
    calibration.write_bytes(content)
    done = subprocess.run([*CAMERA, str(tmp_path), "--calibration", str(calibration)], capture_output=True, text=True, timeout=30)
    assert done.returncode == 2 and "Traceback" not in done.stderr and "calibration" in done.stderr, done.stderr
