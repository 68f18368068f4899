"""The plant's real-camera model: lens distortion, motion blur, rolling shutter, lighting and auto exposure, noise.

Each part is checked against an independent answer: OpenCV's own projection through the lens
model, the motion's image displacement, the lighting factor, the noise formula.
"""

import dataclasses as dc

import cv2
import numpy as np
import pytest

from companion.detection import BlobDetector
from companion.vision import Intrinsics
from ibvs_common.frames import quat_from_euler, quat_integrate
from sitl_plant.exposure import AutoExposure, NoisePool, light_at, sensor_noise, vignette
from sitl_plant.render import Renderer, RenderSettings


def distorted_pixels(camera, normalized):
    """OpenCV's own projection, the independent answer: ideal normalized points (N, 2) -> pixels (N, 2) through the camera's lens model (OpenCV's projection)."""
    pts = np.column_stack([np.asarray(normalized, dtype=np.float64), np.ones(len(normalized))]).reshape(-1, 1, 3)
    d = np.asarray(camera.distortion or (0.0,) * 4, dtype=np.float64)
    zero = np.zeros(3)
    if camera.distortion_model == "equidistant":
        out, _ = cv2.fisheye.projectPoints(pts, zero, zero, camera.matrix, d)
    else:
        out, _ = cv2.projectPoints(pts, zero, zero, camera.matrix, d)
    return out.reshape(-1, 2)


POSE = (np.array([0.03, -0.02, 0.5]), quat_from_euler(0.04, -0.03, 0.3))
LENSES = {
    "plumb_bob": (-0.20, 0.04, 0.0005, -0.0003, 0.0),
    "equidistant": (0.05, -0.01, 0.002, 0.0),
}


def _lensed(case1, model):
    return dc.replace(case1.camera, distortion=LENSES[model], distortion_model=model)


@pytest.mark.parametrize("model", sorted(LENSES))
def test_a_distorted_frame_shows_each_disc_where_opencv_projects_it_and_the_companion_undoes_it(case1, model):
    camera = _lensed(case1, model)
    image = Renderer(camera, case1.landmarks.array).render(*POSE)
    found = BlobDetector().detect(image)
    ideal = case1.camera.normalized(case1.landmarks.array, *POSE)
    expected = distorted_pixels(camera, ideal)
    assert np.abs(expected - case1.camera.to_pixels(ideal)).max() > 2  # visibly distorted
    # a disc's image through the lens is no disc: its centroid is the area centroid of its outline
    # projected by OpenCV (0.1-0.3 px from the image of its centre, for these 13 px discs)
    angles = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    rim = 0.05 * np.column_stack([np.cos(angles), np.sin(angles), np.zeros(720)])
    centroids = []
    for centre in case1.landmarks.array:
        outline = distorted_pixels(camera, case1.camera.normalized(centre + rim, *POSE))
        x, y = outline[:, 0], outline[:, 1]
        cross = x * np.roll(y, -1) - np.roll(x, -1) * y
        centroids.append([((x + np.roll(x, -1)) * cross).sum(), ((y + np.roll(y, -1)) * cross).sum()] / (3 * cross.sum()))
    centroids = np.array(centroids)[np.argsort(expected[:, 0])]
    assert np.abs(found - centroids).max() < 0.1  # px: the lens is drawn where OpenCV's model puts it
    lens = Intrinsics(camera.fx_px, camera.fy_px, camera.cx_px, camera.cy_px, camera.distortion, model)
    assert np.abs(lens.normalize(expected) - ideal).max() < 1e-9  # the companion's inverse of the same model


def test_motion_blur_is_the_mean_view_over_the_exposure_centred_on_the_stamp(case1):
    sharp = Renderer(case1.camera, case1.landmarks.array)
    blur = Renderer(case1.camera, case1.landmarks.array, RenderSettings(exposure_s=0.02, blur_samples=9))
    still = sharp.render(*POSE)
    assert np.abs(blur.render(*POSE, velocity_m_s=np.zeros(3), omega_rad_s=np.zeros(3)).astype(int) - still).max() <= 1
    velocity, rates = np.array([0.0, 0.5, -0.2]), np.array([0.6, 0.0, 0.8])  # m/s world, rad/s body FLU
    moving = blur.render(*POSE, velocity_m_s=velocity, omega_rad_s=rates)
    views = [sharp.render(POSE[0] + velocity * dt, quat_integrate(POSE[1], rates, dt)).astype(float)
             for dt in (np.arange(9) + 0.5) / 9 * 0.02 - 0.01]
    # the plane's homography per pose: the same picture but for the bilinear resampling of each
    # 1 px anti-aliased disc edge (up to a quarter of its step at single pixels)
    error = np.abs(moving - np.mean(views, axis=0))
    assert error.mean() < 0.3 and np.percentile(error, 99) < 8, (error.mean(), np.percentile(error, 99))
    centroids = BlobDetector().detect(moving)
    assert np.abs(centroids - np.mean([BlobDetector().detect(v.astype(np.uint8)) for v in views], axis=0)).max() < 0.05
    assert np.abs(moving.astype(int) - still).max() > 60  # and it is visibly smeared (0.8 rad/s: ~5 px at the edge)
    assert np.abs(centroids - BlobDetector().detect(still)).max() < 0.15  # px: centred on the stamp, no lag


def test_the_blur_takes_as_few_poses_as_keep_them_half_a_pixel_apart_and_matches_a_dense_integral(case1):
    blur = Renderer(case1.camera, case1.landmarks.array, RenderSettings(exposure_s=0.02, blur_samples=32))
    sharp = Renderer(case1.camera, case1.landmarks.array)
    velocity, rates = np.array([0.0, 0.1, 0.0]), np.array([0.15, 0.0, 0.1])  # ~1.5 px of travel: 3-4 poses
    image = blur.render(*POSE, velocity_m_s=velocity, omega_rad_s=rates).astype(float)
    dense = np.mean([sharp.render(POSE[0] + velocity * dt, quat_integrate(POSE[1], rates, dt)).astype(float)
                     for dt in (np.arange(32) + 0.5) / 32 * 0.02 - 0.01], axis=0)
    error = np.abs(image - dense)
    assert error.mean() < 0.2 and np.percentile(error, 99) < 6, (error.mean(), np.percentile(error, 99))
    detect = BlobDetector().detect
    assert np.abs(detect(image.astype(np.uint8)) - detect(np.rint(dense).astype(np.uint8))).max() < 0.05
    # a view that moves less than half a pixel over the exposure is drawn once: the sharp frame
    slow = blur.render(*POSE, velocity_m_s=velocity / 20, omega_rad_s=rates / 20)
    assert np.array_equal(slow, sharp.render(*POSE))


@pytest.mark.parametrize("lens", [None, "plumb_bob"])
def test_a_rolling_shutter_shows_each_disc_where_the_pose_of_its_rows_time_puts_it(case1, lens):
    camera = case1.camera if lens is None else _lensed(case1, lens)
    readout = 0.05  # s, top row to bottom; the middle row at the stamp
    rolling = Renderer(camera, case1.landmarks.array, RenderSettings(rolling_shutter_s=readout))
    sharp = Renderer(camera, case1.landmarks.array)
    velocity, rates = np.array([1.0, -0.8, 0.2]), np.array([2.5, -2.0, 3.0])  # m/s world, rad/s body FLU

    def at(dt):  # the global shutter's view dt (s) from the stamp
        return sharp.render(POSE[0] + velocity * dt, quat_integrate(POSE[1], rates, dt))

    detect = BlobDetector().detect
    image = rolling.render(*POSE, velocity_m_s=velocity, omega_rad_s=rates)
    found, still = detect(image), detect(at(0.0))
    assert np.abs(found - still).max() > 1.5  # rows away from the middle are visibly elsewhere
    for point in found:
        row_time = 0.0
        for _ in range(3):  # the time of the row where the disc is seen, the view of that time
            expected = detect(at(row_time))
            nearest = expected[np.argmin(np.linalg.norm(expected - point, axis=1))]
            row_time = (nearest[1] / (camera.height_px - 1) - 0.5) * readout
        assert np.linalg.norm(nearest - point) < 0.15, (point, nearest)
    # a still camera: the rolling shutter changes nothing
    assert np.abs(rolling.render(*POSE, velocity_m_s=np.zeros(3), omega_rad_s=np.zeros(3)).astype(int) - at(0.0)).max() <= 1


def test_the_noise_pool_gives_each_frame_independent_samples_placed_by_its_own_rng():
    pool = NoisePool(seed=3)
    a = pool.normal((240, 320), np.random.default_rng((7, 1)))
    b = pool.normal((240, 320), np.random.default_rng((7, 2)))
    assert np.array_equal(a, pool.normal((240, 320), np.random.default_rng((7, 1))))  # seeded: the same frame again
    assert abs(a.mean()) < 0.01 and abs(a.std() - 1) < 0.01
    assert abs(np.corrcoef(a.ravel(), b.ravel())[0, 1]) < 0.02
    assert abs(np.corrcoef(a[:, :-1].ravel(), a[:, 1:].ravel())[0, 1]) < 0.02  # neighbours independent
    with pytest.raises(ValueError, match="pool larger"):
        NoisePool(size=1000).normal((40, 40), np.random.default_rng())


def test_a_lighting_step_darkens_the_frame_and_auto_exposure_restores_it_within_a_few_frames(case1):
    settings = RenderSettings(lighting_steps=((1.0, 0.5),))
    renderer = Renderer(case1.camera, case1.landmarks.array, settings)
    exposure = AutoExposure(speed=0.3)
    means = []
    for k in range(20):
        image = renderer.render(*POSE, time_s=0.9 + 0.033 * k, gain=exposure.gain)
        exposure.meter(image)
        means.append(float(image.mean()))
    assert light_at(settings.lighting_steps, 0.99) == 1.0 and light_at(settings.lighting_steps, 1.0) == 0.5
    assert means[4] == pytest.approx(means[0] / 2, rel=0.02)  # the cloud: half the light, at gain 1
    assert abs(means[-1] / means[0] - 1) < 0.03  # 15 frames later the gain has made up for it
    assert 1.9 < exposure.gain < 2.1


def test_vignetting_and_sensor_noise_follow_their_formulas():
    v = vignette(320, 240, 159.5, 119.5, 0.3)
    assert v[120, 160] == pytest.approx(1.0, abs=1e-4) and v[0, 0] == pytest.approx(0.7, abs=1e-6)
    rng = np.random.default_rng(0)
    for grey in (20.0, 200.0):
        flat = np.full((400, 400), grey, np.float32)
        noisy = sensor_noise(flat, full_well_e=6000.0, read_noise=2.0, normal=NoisePool(1).normal(flat.shape, rng))
        assert noisy.std() == pytest.approx(np.sqrt(grey * 255 / 6000 + 4.0), rel=0.02)
        assert noisy.mean() == pytest.approx(grey, abs=0.05)


def test_bad_camera_model_values_are_refused_naming_the_key(case1):
    with pytest.raises(ValueError, match="plumb_bob distortion takes 4 or 5"):
        dc.replace(case1.camera, distortion=(0.1, 0.2, 0.3))
    with pytest.raises(ValueError, match="distortion_model must be one of"):
        dc.replace(case1.camera, distortion=(0.1, 0.0, 0.0, 0.0), distortion_model="fisheye")
    with pytest.raises(ValueError, match="lighting_steps"):
        RenderSettings(lighting_steps=((1.0, 0.0),))
    with pytest.raises(ValueError, match="exposure_s"):
        RenderSettings(exposure_s=0.5)
    with pytest.raises(ValueError, match="rolling_shutter_s"):
        RenderSettings(rolling_shutter_s=-0.01)
