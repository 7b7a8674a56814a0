"""Headless rendering, trajectory overlay and video files."""

from __future__ import annotations

import os
from pathlib import Path

import imageio.v2 as imageio
import numpy as np
import pytest

from mplib.errors import ParameterError
from sim import TrajectoryDriver, lane_following_trajectory
from sim._video import VideoRecorder, draw_polyline, draw_trajectory


@pytest.fixture(scope="module")
def driver() -> TrajectoryDriver:
    d = TrajectoryDriver("highway-fast-v0", render_mode="rgb_array")
    d.reset(seed=0)
    return d


def test_rendered_frame_is_not_black(driver: TrajectoryDriver) -> None:
    assert os.environ.get("SDL_VIDEODRIVER") != "dummy"
    frame = driver.frame()
    assert frame.dtype == np.uint8 and frame.shape == (150, 600, 3)
    assert frame.std() > 10.0 and (frame.max(axis=2) > 50).mean() > 0.5
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 5  # road, lane marks, vehicles


def test_world_to_pixels_matches_viewer_centering(driver: TrajectoryDriver) -> None:
    driver.frame()
    px = driver.world_to_pixels(driver.ego.position[None, :])[0]
    # highway-env centres the ego at centering_position of the screen
    cx, cy = driver.config["centering_position"]
    assert px[0] == pytest.approx(cx * driver.config["screen_width"], abs=1.0)
    assert px[1] == pytest.approx(cy * driver.config["screen_height"], abs=1.0)


def test_overlay_draws_plan_pixels(driver: TrajectoryDriver) -> None:
    plan = lane_following_trajectory(driver, 3.0)
    base = driver.frame()
    over = draw_trajectory(driver, base, plan)
    changed = np.any(over != base, axis=2)
    px = driver.world_to_pixels(plan[:, 1:3])
    ahead = px[len(px) // 2]  # a plan point ahead of the ego, on screen
    r, c = int(round(ahead[1])), int(round(ahead[0]))
    assert changed[r - 2:r + 3, c - 2:c + 3].any()
    assert 0 < changed.mean() < 0.1
    np.testing.assert_array_equal(driver.frame(plan), over)


def test_follow_records_frames_and_video(driver: TrajectoryDriver, tmp_path: Path) -> None:
    driver.reset(seed=1)
    plan = lane_following_trajectory(driver, 1.0)
    result = driver.follow(plan, 1.0, record_frames=True, overlay=False)
    assert result.frames is not None and len(result.frames) == 5
    gif = tmp_path / "ep.gif"
    with VideoRecorder(gif, fps=5, driver=driver) as video:
        for frame in result.frames:
            video.add_frame(frame)
        video.add_frame(driver.frame(), plan=plan)
    frames = imageio.mimread(gif)
    assert len(frames) == 6 and np.asarray(frames[0]).std() > 10.0
    mp4 = tmp_path / "ep.mp4"
    with VideoRecorder(mp4, fps=5) as video:
        for frame in result.frames:
            video.add_frame(frame)
    assert mp4.stat().st_size > 1000


def test_video_errors(tmp_path: Path) -> None:
    with pytest.raises(ParameterError):
        VideoRecorder(tmp_path / "x.avi")
    with pytest.raises(ParameterError):
        VideoRecorder(tmp_path / "x.gif", fps=0)
    rec = VideoRecorder(tmp_path / "x.gif")
    with pytest.raises(ParameterError):
        rec.add_frame(np.zeros((4, 4)))
    with pytest.raises(ParameterError):
        rec.add_frame(np.zeros((4, 4, 3), np.uint8), plan=np.zeros((2, 5)))
    assert rec.close() is None  # nothing written without frames
    line = draw_polyline(np.zeros((10, 10, 3), np.uint8), [[1, 1], [8, 8]], color=(255, 0, 0), width=1)
    assert line[5, 5, 0] == 255 and line[5, 5, 1] == 0 and line[1, 8].sum() == 0


def test_legend_and_caption(driver: TrajectoryDriver, tmp_path: Path) -> None:
    from sim._video import LEGEND, annotate_frame, save_video

    base = driver.frame()
    out = annotate_frame(base, "highway-fast-v0 · seed 0 · 24.0 m/s")
    assert out.shape == (base.shape[0] + 16, base.shape[1], 3)
    for i, (_, color) in enumerate(LEGEND):  # each swatch in its colour, top-left
        np.testing.assert_array_equal(out[8 + 13 * i + 5, 12], color)
    bar = out[base.shape[0]:]
    assert (bar.max(axis=2) > 200).mean() > 0.01 and np.median(bar) < 60  # white text on a dark bar
    np.testing.assert_array_equal(out[60:base.shape[0], 200:], base[60:, 200:])  # the scene itself untouched
    plain = annotate_frame(base, None, legend=False)
    np.testing.assert_array_equal(plain, base)
    gif = tmp_path / "c.gif"
    save_video(gif, [base, base], fps=5, captions=["a", "b"])
    frames = imageio.mimread(gif)
    assert len(frames) == 2 and np.asarray(frames[0]).shape[0] == base.shape[0] + 16
    with pytest.raises(ParameterError):
        save_video(gif, [base, base], captions=["only one"])
