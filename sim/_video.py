"""Headless frames and videos of highway-env episodes, with planned trajectories drawn on top.

Frames come from highway-env's offscreen viewer (``render_mode="rgb_array"``). Do not set
``SDL_VIDEODRIVER=dummy``: every frame would be black. :func:`ensure_headless` sets it to
``offscreen`` when it is unset.

World positions [m] map to frame pixels like highway-env's ``WorldSurface.pos2pix``:
``pixel = (position − origin) · scaling`` with the viewer's current ``origin`` [m] and
``scaling`` [px/m], column from x and row from y (highway-env draws +y downwards). Project right
after rendering, while the viewer still centres on the same ego position.

Videos are written with imageio: ``.gif`` (Pillow) or ``.mp4`` (needs ``imageio-ffmpeg``, the
``video`` extra). :func:`save_video` draws a legend (ego, others, plan, in highway-env's colours) in the
top-left corner of every frame and, when given, a caption bar (for example env, seed and the ego's speed)
along the bottom (:func:`annotate_frame`).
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

__all__ = ["VideoRecorder", "annotate_frame", "draw_trajectory", "ensure_headless", "save_video", "PLAN_COLOR",
           "LEGEND"]

PLAN_COLOR: tuple[int, int, int] = (220, 30, 200)  # magenta, RGB
#: Legend entries: highway-env draws the ego green (``VehicleGraphics.EGO_COLOR``) and IDM traffic blue.
LEGEND: tuple[tuple[str, tuple[int, int, int]], ...] = (
    ("ego", (50, 200, 0)), ("others", (100, 200, 255)), ("plan", PLAN_COLOR))
_CAPTION_PX = 16  # height of the caption bar [px]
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


def annotate_frame(frame: ArrayLike, caption: str | None = None, legend: bool = True) -> NDArray[np.uint8]:
    """Draw the legend and a caption on a copy of a frame.

    Parameters
    ----------
    frame : array_like of shape (H, W, 3)
        uint8 RGB image.
    caption : str, optional
        Text of a dark bar added below the frame (the output is then ``_CAPTION_PX`` rows taller).
    legend : bool
        Draw the :data:`LEGEND` box (coloured swatch + name per entry) in the top-left corner.

    Returns
    -------
    ndarray of shape (H, W, 3) or (H + 16, W, 3)
        The annotated frame.
    """
    import pygame

    img = np.ascontiguousarray(np.asarray(frame, dtype=np.uint8))
    if img.ndim != 3 or img.shape[2] != 3:
        raise ParameterError(f"A video frame must have shape (H, W, 3). Got {img.shape} instead.")
    if not pygame.font.get_init():
        pygame.font.init()
    font = pygame.font.Font(None, 16)
    h, w = img.shape[:2]
    surface = pygame.Surface((w, h + (_CAPTION_PX if caption is not None else 0)))
    surface.blit(pygame.surfarray.make_surface(np.swapaxes(img, 0, 1)), (0, 0))
    if legend:
        labels = [font.render(name, True, (255, 255, 255)) for name, _ in LEGEND]
        box_w = 18 + max(lb.get_width() for lb in labels) + 6
        box = pygame.Surface((box_w, 6 + 13 * len(LEGEND)))
        box.set_alpha(170)
        box.fill((30, 30, 30))
        surface.blit(box, (4, 4))
        for i, ((_, color), label) in enumerate(zip(LEGEND, labels, strict=True)):
            y = 8 + 13 * i
            pygame.draw.rect(surface, color, (8, y + 1, 10, 8))
            surface.blit(label, (22, y))
    if caption is not None:
        pygame.draw.rect(surface, (30, 30, 30), (0, h, w, _CAPTION_PX))
        surface.blit(font.render(caption, True, (255, 255, 255)), (4, h + 3))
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


def save_video(path: str | os.PathLike[str], frames: list[NDArray[np.uint8]], fps: float = 15.0, *,
               captions: str | list[str] | None = None, legend: bool = True) -> Path:
    """Write frames as a GIF or MP4, with the legend and optional captions drawn on (:func:`annotate_frame`).

    Parameters
    ----------
    path : str or path-like
        ``.gif`` or ``.mp4`` file.
    frames : list of ndarray of shape (H, W, 3)
        uint8 RGB frames, all the same size.
    fps : float
        Frames per second [Hz].
    captions : str or list of str, optional
        One caption for every frame, or one per frame (e.g. ``"highway-fast-v0 · seed 0 · 24.1 m/s"``).
    legend : bool
        Draw the legend (ego, others, plan) on every frame.

    Returns
    -------
    pathlib.Path
        The written file.
    """
    import imageio.v2 as imageio

    out = _check_path(path)
    if not frames:
        raise ParameterError("save_video needs at least one frame. Got 0 instead.")
    if isinstance(captions, str) or captions is None:
        per_frame: list[str | None] = [captions] * len(frames)
    else:
        per_frame = list(captions)
        if len(per_frame) != len(frames):
            raise ParameterError(f"save_video needs one caption per frame ({len(frames)}). "
                                 f"Got {len(per_frame)} instead.")
    if legend or captions is not None:
        frames = [annotate_frame(f, c, legend) for f, c in zip(frames, per_frame, strict=True)]
    kwargs: dict[str, Any]
    if out.suffix.lower() == ".gif":
        kwargs = {"duration": 1000.0 / fps, "loop": 0}  # Pillow plugin: ms per frame
    else:
        kwargs = {"fps": fps, "macro_block_size": 2, "codec": "libx264", "pixelformat": "yuv420p"}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        imageio.mimwrite(out, [np.asarray(f, dtype=np.uint8) for f in frames], **kwargs)
    return out
