"""Headless frames and videos of highway-env episodes, with planned trajectories drawn on top.

Frames come from highway-env's offscreen viewer (``render_mode="rgb_array"``). Do not set
``SDL_VIDEODRIVER=dummy``: every frame would be black. :func:`ensure_headless` sets it to
``offscreen`` when it is unset.

World positions [m] map to frame pixels like highway-env's ``WorldSurface.pos2pix``:
``pixel = (position − origin) · scaling`` with the viewer's current ``origin`` [m] and
``scaling`` [px/m], column from x and row from y (highway-env draws +y downwards). Project right
after rendering, while the viewer still centres on the same ego position.

Videos are written with imageio: ``.gif`` (Pillow) or ``.mp4`` (needs ``imageio-ffmpeg``, the
``video`` extra).
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mplib.errors import ParameterError

if TYPE_CHECKING:
    from sim._driver import TrajectoryDriver

__all__ = ["VideoRecorder", "draw_trajectory", "ensure_headless", "save_video", "PLAN_COLOR"]

PLAN_COLOR: tuple[int, int, int] = (220, 30, 200)  # magenta, RGB
VIDEO_SUFFIXES: tuple[str, ...] = (".gif", ".mp4")


def ensure_headless() -> None:
    """Make pygame render offscreen: set ``SDL_VIDEODRIVER=offscreen`` if unset; warn on ``dummy``."""
    driver = os.environ.get("SDL_VIDEODRIVER")
    if driver is None:
        os.environ["SDL_VIDEODRIVER"] = "offscreen"
    elif driver == "dummy":
        warnings.warn("SDL_VIDEODRIVER=dummy makes highway-env frames black; unset it or use 'offscreen'.",
                      RuntimeWarning, stacklevel=2)


def draw_polyline(frame: NDArray[np.uint8], pixels: ArrayLike, color: tuple[int, int, int] = PLAN_COLOR,
                  width: int = 2) -> NDArray[np.uint8]:
    """Draw a polyline on a copy of an RGB frame.

    Parameters
    ----------
    frame : ndarray of shape (H, W, 3)
        uint8 image.
    pixels : array_like of shape (n, 2)
        Vertices ``(column, row)`` [px]; points outside the frame are clipped by the drawing.
    color : tuple of int
        RGB colour.
    width : int
        Line width [px].

    Returns
    -------
    ndarray of shape (H, W, 3)
        The frame with the line.
    """
    import pygame

    pts = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    out = np.ascontiguousarray(frame, dtype=np.uint8)
    if pts.shape[0] == 0:
        return out.copy()
    surface = pygame.surfarray.make_surface(np.swapaxes(out, 0, 1))
    if pts.shape[0] >= 2:
        pygame.draw.lines(surface, color, False, [tuple(p) for p in pts.tolist()], width)
    for p in pts[[0, -1]]:
        pygame.draw.circle(surface, color, (float(p[0]), float(p[1])), max(2, width + 1))
    return np.ascontiguousarray(np.swapaxes(pygame.surfarray.array3d(surface), 0, 1))


def draw_trajectory(driver: TrajectoryDriver, frame: NDArray[np.uint8], trajectory: ArrayLike,
                    color: tuple[int, int, int] = PLAN_COLOR, width: int = 2) -> NDArray[np.uint8]:
    """Draw a world-frame trajectory over a frame just rendered by ``driver``.

    Parameters
    ----------
    driver : TrajectoryDriver
        The driver whose viewer rendered ``frame`` (its transform is used).
    frame : ndarray of shape (H, W, 3)
        uint8 image from :meth:`TrajectoryDriver.frame` or ``env.render()``.
    trajectory : array_like of shape (n, 5) or (n, 2)
        ``[t, x, y, theta, v]`` rows (x, y in columns 1, 2) or plain ``[x, y]`` rows [m].
    color : tuple of int
        RGB colour.
    width : int
        Line width [px].

    Returns
    -------
    ndarray of shape (H, W, 3)
        A copy of the frame with the trajectory.
    """
    traj = np.asarray(trajectory, dtype=np.float64)
    if traj.ndim != 2 or traj.shape[1] not in (2, 5):
        raise ParameterError(f"A trajectory to draw must have shape (n, 5) or (n, 2). Got {traj.shape} instead.")
    xy = traj[:, 1:3] if traj.shape[1] == 5 else traj
    return draw_polyline(frame, driver.world_to_pixels(xy), color, width)


def _check_path(path: str | os.PathLike[str]) -> Path:
    out = Path(path)
    if out.suffix.lower() not in VIDEO_SUFFIXES:
        raise ParameterError(f"A video path must end in {' or '.join(VIDEO_SUFFIXES)}. Got {str(path)!r}.")
    if out.suffix.lower() == ".mp4":
        try:
            import imageio_ffmpeg  # noqa: F401
        except ImportError:
            raise ParameterError("Writing .mp4 needs imageio-ffmpeg (pip install 'mplib[video]'); "
                                 "use a .gif path instead.") from None
    out.parent.mkdir(parents=True, exist_ok=True)
    return out


class VideoRecorder:
    """Collect frames and write them as a GIF or MP4 on :meth:`close`.

    Parameters
    ----------
    path : str or path-like
        Output file, ``.gif`` or ``.mp4``.
    fps : float
        Frames per second [Hz] (use the simulation frequency for real time).
    driver : TrajectoryDriver, optional
        Needed to draw ``plan`` arguments of :meth:`add_frame` (for the world-to-pixel transform).

    Examples
    --------
    >>> with VideoRecorder("results/episode.gif", fps=15, driver=driver) as video:  # doctest: +SKIP
    ...     video.add_frame(driver.frame(), plan=trajectory)
    """

    def __init__(self, path: str | os.PathLike[str], fps: float = 15.0,
                 driver: TrajectoryDriver | None = None) -> None:
        if not (isinstance(fps, int | float) and np.isfinite(fps) and fps > 0):
            raise ParameterError(f"The 'fps' parameter of VideoRecorder must be a positive float [Hz]. Got {fps!r}.")
        self.path = _check_path(path)
        self.fps = float(fps)
        self.driver = driver
        self.frames: list[NDArray[np.uint8]] = []
        self.closed = False

    def add_frame(self, frame: ArrayLike, plan: ArrayLike | None = None) -> None:
        """Append a frame, optionally drawing a planned trajectory over it first.

        Parameters
        ----------
        frame : array_like of shape (H, W, 3)
            uint8 RGB image.
        plan : array_like of shape (n, 5) or (n, 2), optional
            World trajectory to draw (needs ``driver``).
        """
        image = np.asarray(frame)
        if image.ndim != 3 or image.shape[2] != 3:
            raise ParameterError(f"A video frame must have shape (H, W, 3). Got {image.shape} instead.")
        image = image.astype(np.uint8, copy=False)
        if plan is not None:
            if self.driver is None:
                raise ParameterError("VideoRecorder.add_frame(plan=...) needs VideoRecorder(driver=...).")
            image = draw_trajectory(self.driver, image, plan)
        self.frames.append(np.ascontiguousarray(image))

    def close(self) -> Path | None:
        """Write the video (if any frame was added) and return its path."""
        if self.closed:
            return self.path if self.frames else None
        self.closed = True
        if not self.frames:
            return None
        save_video(self.path, self.frames, self.fps)
        return self.path

    def __enter__(self) -> VideoRecorder:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def save_video(path: str | os.PathLike[str], frames: list[NDArray[np.uint8]], fps: float = 15.0) -> Path:
    """Write frames as a GIF or MP4.

    Parameters
    ----------
    path : str or path-like
        ``.gif`` or ``.mp4`` file.
    frames : list of ndarray of shape (H, W, 3)
        uint8 RGB frames, all the same size.
    fps : float
        Frames per second [Hz].

    Returns
    -------
    pathlib.Path
        The written file.
    """
    import imageio.v2 as imageio

    out = _check_path(path)
    if not frames:
        raise ParameterError("save_video needs at least one frame. Got 0 instead.")
    kwargs: dict[str, Any]
    if out.suffix.lower() == ".gif":
        kwargs = {"duration": 1000.0 / fps, "loop": 0}  # Pillow plugin: ms per frame
    else:
        kwargs = {"fps": fps, "macro_block_size": 2, "codec": "libx264", "pixelformat": "yuv420p"}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        imageio.mimwrite(out, [np.asarray(f, dtype=np.uint8) for f in frames], **kwargs)
    return out
