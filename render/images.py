"""Image files through OpenImageIO: 8-bit PNG, float EXR (colour and depth), MP4 video.

Metadata (frame, camera pose, actor, view, ...) travels in the image spec's attributes, under
``mhvcsp:<key>``, as text (PNG keeps only text; `read_image` turns numbers back), a camera pose as 16 numbers (row-major
camera-to-world) in ``mhvcsp:camera_pose``; EXR files also get OpenEXR's standard
``worldtocamera`` matrix.
"""
from __future__ import annotations

from pathlib import Path
from typing import Iterable, Mapping

import numpy as np

from mhvcsp.errors import InputNotFoundError, MeshError, OutputError

__all__ = ["write_image", "read_image", "write_video", "VideoWriter", "to_float", "to_uint8", "label"]


def to_float(img: np.ndarray) -> np.ndarray:
    """(h, w, c) float32 in [0, 1] from uint8 (divided by 255) or float input."""
    img = np.asarray(img)
    if img.dtype == np.uint8:
        return img.astype(np.float32) / 255.0
    return img.astype(np.float32, copy=False)


def to_uint8(img: np.ndarray) -> np.ndarray:
    """(h, w, c) uint8 from float in [0, 1] (rounded, clipped) or uint8 input."""
    img = np.asarray(img)
    if img.dtype == np.uint8:
        return img
    return np.clip(np.rint(np.asarray(img, dtype=np.float64) * 255.0), 0, 255).astype(np.uint8)


def _set_metadata(spec, metadata: Mapping | None, exr: bool) -> None:
    import OpenImageIO as oiio

    spec.attribute("Software", "mhvcsp render")
    for key, value in (metadata or {}).items():
        name = f"mhvcsp:{key}"
        if key == "camera_pose":
            pose = np.asarray(value, dtype=np.float64).reshape(4, 4)
            spec.attribute(name, " ".join(f"{x:.9g}" for x in pose.ravel()))
            if exr:
                w2c = np.linalg.inv(pose).astype(np.float32)
                # OpenEXR stores matrices row-vector style: the transpose of ours
                spec.attribute("worldtocamera", oiio.TypeDesc("matrix"), tuple(w2c.T.ravel()))
        else:
            # strings everywhere: PNG keeps only text chunks; read_image parses numbers back
            spec.attribute(name, str(int(value)) if isinstance(value, (bool, np.bool_)) else str(value))


def _parse(value):
    for kind in (int, float):
        try:
            return kind(value)
        except (TypeError, ValueError):
            pass
    return value


def write_image(path: str | Path, color: np.ndarray, *, depth: np.ndarray | None = None,
                metadata: Mapping | None = None) -> Path:
    """Write `color` (h, w, 3|4) uint8 or float [0, 1] to `path` (.png 8-bit, .exr float).

    For EXR, `depth` (h, w) float metres is added as channel ``Z`` and colour is stored as
    half floats. `metadata` becomes ``mhvcsp:<key>`` attributes (see the module docstring).
    """
    import OpenImageIO as oiio

    path = Path(path)
    color = np.asarray(color)
    if color.ndim == 2:
        color = color[..., None]
    if color.ndim != 3 or color.shape[2] not in (1, 3, 4):
        raise ValueError(f"image for {path} must be (h, w, 1|3|4), got shape {color.shape}")
    ext = path.suffix.lower()
    h, w, c = color.shape
    if ext == ".exr":
        pixels = to_float(color)
        names = ["R", "G", "B", "A"][:c] if c > 1 else ["Y"]
        if depth is not None:
            d = np.asarray(depth, dtype=np.float32)
            if d.shape != (h, w):
                raise ValueError(f"depth for {path} must be {(h, w)}, got {d.shape}")
            pixels = np.concatenate([pixels, d[..., None]], axis=2)
            names.append("Z")
        spec = oiio.ImageSpec(w, h, pixels.shape[2], oiio.FLOAT)
        spec.channelnames = tuple(names)
        if depth is not None:
            spec.channelformats = tuple([oiio.TypeDesc("half")] * c + [oiio.TypeDesc("float")])
        else:
            spec.set_format(oiio.HALF)
        spec.attribute("compression", "zip")
        data = pixels
    elif ext in (".png", ".jpg", ".jpeg", ".tif", ".tiff"):
        data = to_uint8(color)
        spec = oiio.ImageSpec(w, h, c, oiio.UINT8)
    else:
        raise ValueError(f"unknown image type {path.suffix!r} for {path}; use .png or .exr")
    _set_metadata(spec, metadata, exr=ext == ".exr")
    path.parent.mkdir(parents=True, exist_ok=True)
    out = oiio.ImageOutput.create(str(path))
    if out is None or not out.open(str(path), spec):
        raise OutputError(f"cannot write image {path}: {oiio.geterror() or 'open failed'}; check the folder")
    ok = out.write_image(np.ascontiguousarray(data))
    out.close()
    if not ok:
        raise OutputError(f"cannot write image {path}: {out.geterror()}; check the disk space")
    return path


def read_image(path: str | Path) -> tuple[np.ndarray, dict]:
    """Read an image: ``(pixels (h, w, c) float32 in [0, 1] for 8-bit files, metadata)``.

    `metadata` holds the ``mhvcsp:`` attributes without the prefix (camera_pose as (4, 4)),
    plus ``channels`` (the channel names).
    """
    import OpenImageIO as oiio

    path = Path(path)
    if not path.is_file():
        raise InputNotFoundError(f"image {path} does not exist; check the path")
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise MeshError(f"image {path} cannot be read: {oiio.geterror()}; is it a PNG or EXR file?")
    try:
        spec = inp.spec()
        pixels = inp.read_image(format=oiio.FLOAT)
    finally:
        inp.close()
    if pixels is None:
        raise MeshError(f"image {path} cannot be decoded; the file may be truncated")
    meta = {"channels": list(spec.channelnames)}
    for attr in spec.extra_attribs:
        if attr.name.startswith("mhvcsp:"):
            key = attr.name[len("mhvcsp:"):]
            value = attr.value
            if key == "camera_pose":
                value = np.array([float(x) for x in str(value).split()]).reshape(4, 4)
            meta[key] = _parse(value)
    return np.asarray(pixels, dtype=np.float32).reshape(spec.height, spec.width, spec.nchannels), meta


class VideoWriter:
    """Streaming H.264 MP4 encoder (imageio-ffmpeg); use as a context manager.

    ``append`` takes (h, w, 3) uint8 frames of one size; odd sizes are padded by one black
    pixel (H.264 needs even dimensions). Nothing is written when no frame was appended.
    """

    def __init__(self, path: str | Path, *, fps: float = 25.0, quality: int = 7):
        self.path = Path(path)
        self.fps, self.quality = float(fps), int(quality)
        self._writer = None
        self._size = None
        self.n_frames = 0

    def append(self, frame: np.ndarray) -> None:
        import imageio_ffmpeg

        img = to_uint8(np.asarray(frame))[..., :3]
        h, w = img.shape[:2]
        size = (w + w % 2, h + h % 2)
        if self._writer is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._size = size
            self._writer = imageio_ffmpeg.write_frames(
                str(self.path), size, fps=self.fps, quality=self.quality, macro_block_size=1,
                pix_fmt_out="yuv420p", ffmpeg_log_level="error")
            self._writer.send(None)
        elif size != self._size:
            raise ValueError(f"video {self.path}: frame {self.n_frames} is {w}x{h}, the first was "
                             f"{self._size[0]}x{self._size[1]}; render every frame at one size")
        if size != (w, h):
            img = np.pad(img, ((0, size[1] - h), (0, size[0] - w), (0, 0)))
        self._writer.send(np.ascontiguousarray(img))
        self.n_frames += 1

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def __enter__(self) -> "VideoWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def write_video(path: str | Path, frames: Iterable[np.ndarray], *, fps: float = 25.0,
                quality: int = 7) -> Path:
    """Encode (h, w, 3) uint8 frames as an H.264 MP4 (see `VideoWriter`); returns `path`."""
    with VideoWriter(path, fps=fps, quality=quality) as video:
        for frame in frames:
            video.append(frame)
    if video.n_frames == 0:
        raise ValueError(f"video {path}: no frames to write")
    return Path(path)


def label(img: np.ndarray, text: str, *, size: int = 14, xy: tuple[int, int] | None = None,
          color=(0.0, 0.0, 0.0)) -> np.ndarray:
    """A copy of `img` (h, w, 3) uint8 with `text` drawn at `xy` (default: top left)."""
    import OpenImageIO as oiio

    buf = oiio.ImageBuf(np.ascontiguousarray(to_float(img)))
    x, y = xy if xy is not None else (4, size + 2)
    oiio.ImageBufAlgo.render_text(buf, int(x), int(y), text, int(size), "", tuple(float(c) for c in color))
    out = buf.get_pixels(oiio.FLOAT).reshape(img.shape[0], img.shape[1], -1)
    return to_uint8(out)
