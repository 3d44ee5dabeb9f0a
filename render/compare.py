"""Image comparison with OpenImageIO's three-threshold rule (as in ``idiff``), plus PSNR.

A pixel *fails* when any channel differs by more than `fail`, and *warns* above `warn`. The
comparison fails when more than `failpercent` per cent of the pixels fail, when any pixel
differs by more than `hardfail`, or when the sizes or channel counts differ. Values are compared
as floats in [0, 1] (8-bit images are divided by 255, so one 8-bit step is 0.0039).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .images import read_image, to_float, to_uint8, write_image

__all__ = ["Comparison", "compare"]


@dataclass(frozen=True)
class Comparison:
    """What `compare` found.

    Attributes
    ----------
    passed : bool
        The images agree within the thresholds.
    warned : bool
        More than `warnpercent` per cent of the pixels differ by more than `warn`.
    message : str
        One sentence: the verdict, the figures, and the files written on failure.
    mean_error, rms_error, max_error : float
        Over all channels, in [0, 1] units.
    psnr : float
        Peak signal-to-noise ratio, dB (``inf`` for identical images).
    max_pixel : (int, int)
        (x, y) of the largest difference.
    n_fail, n_warn, n_pixels : int
    fail_percent : float
        Per cent of pixels above `fail`.
    files : dict[str, Path]
        ``actual``, ``reference`` and ``diff`` (differences x10) written on failure.
    """

    passed: bool
    warned: bool
    message: str
    mean_error: float = float("nan")
    rms_error: float = float("nan")
    max_error: float = float("nan")
    psnr: float = float("nan")
    max_pixel: tuple = (-1, -1)
    n_fail: int = 0
    n_warn: int = 0
    n_pixels: int = 0
    fail_percent: float = float("nan")
    files: dict = field(default_factory=dict)

    def __bool__(self) -> bool:
        return self.passed


def _load(img, what: str) -> tuple[np.ndarray, str]:
    if isinstance(img, (str, Path)):
        pixels, _ = read_image(img)
        return pixels, str(img)
    arr = np.asarray(img)
    if arr.ndim == 2:
        arr = arr[..., None]
    if arr.ndim != 3:
        raise ValueError(f"{what} image must be (h, w, c), got shape {arr.shape}")
    return to_float(arr), f"the {what} array"


def _write_failure(diff_dir: Path, name: str, a: np.ndarray, b: np.ndarray | None) -> dict:
    diff_dir.mkdir(parents=True, exist_ok=True)
    files = {"actual": write_image(diff_dir / f"{name}_actual.png", _rgb(a))}
    if b is not None:
        files["reference"] = write_image(diff_dir / f"{name}_reference.png", _rgb(b))
        if a.shape == b.shape:
            diff = np.clip(np.abs(a - b) * 10.0, 0.0, 1.0)
            files["diff"] = write_image(diff_dir / f"{name}_diff.png", _rgb(diff))
    return files


def _rgb(img: np.ndarray) -> np.ndarray:
    img = to_uint8(np.clip(img, 0.0, 1.0))
    if img.shape[2] == 1:
        return np.repeat(img, 3, axis=2)
    return img[..., :3] if img.shape[2] > 4 else img


def compare(
    actual,
    reference,
    *,
    fail: float = 0.016,
    failpercent: float = 1.0,
    hardfail: float | None = None,
    warn: float | None = None,
    warnpercent: float = 10.0,
    diff_dir: str | Path | None = None,
    name: str = "image",
) -> Comparison:
    """Compare two images (paths, or (h, w, c) uint8/float arrays) with OpenImageIO.

    Parameters
    ----------
    fail : float
        Per-pixel failure threshold on the largest channel difference, [0, 1] units.
    failpercent : float
        Allowed percentage of failing pixels.
    hardfail : float or None
        The comparison fails when any pixel differs by more than this.
    warn : float or None
        Per-pixel warning threshold (default `fail` / 2); `warnpercent` as for `fail`.
    diff_dir : path or None
        On failure, ``NAME_actual.png``, ``NAME_reference.png`` and ``NAME_diff.png``
        (absolute differences x10) are written here and named in the message.
    """
    import OpenImageIO as oiio

    if not fail >= 0 or not 0 <= failpercent <= 100 or (hardfail is not None and not hardfail >= 0):
        raise ValueError(
            f"compare thresholds fail={fail}, failpercent={failpercent}, hardfail={hardfail} must be "
            "non-negative (failpercent at most 100)"
        )
    warn = fail / 2 if warn is None else float(warn)
    a, a_name = _load(actual, "actual")
    b, b_name = _load(reference, "reference")

    def failed(msg: str, **figures) -> Comparison:
        files = {}
        if diff_dir is not None:
            files = _write_failure(Path(diff_dir), name, a, b)
            msg += "; wrote " + ", ".join(str(p) for p in files.values())
        return Comparison(passed=False, warned=False, message=msg, files=files, **figures)

    if a.shape[:2] != b.shape[:2]:
        return failed(
            f"{name}: size mismatch, {a_name} is {a.shape[1]}x{a.shape[0]} but {b_name} is "
            f"{b.shape[1]}x{b.shape[0]}; render at the reference size or update the reference"
        )
    if a.shape[2] != b.shape[2]:
        return failed(
            f"{name}: channel mismatch, {a_name} has {a.shape[2]} channels but {b_name} has "
            f"{b.shape[2]}; compare images of the same kind"
        )
    buf_a, buf_b = oiio.ImageBuf(np.ascontiguousarray(a)), oiio.ImageBuf(np.ascontiguousarray(b))
    # (res.error is set whenever a pixel fails, so it is not an error flag here)
    res = oiio.ImageBufAlgo.compare(buf_a, buf_b, float(fail), float(warn))
    n_pixels = a.shape[0] * a.shape[1]
    fail_pct = 100.0 * res.nfail / n_pixels
    warn_pct = 100.0 * res.nwarn / n_pixels
    figures = dict(
        mean_error=float(res.meanerror), rms_error=float(res.rms_error), max_error=float(res.maxerror),
        psnr=float(res.PSNR) if res.maxerror > 0 else float("inf"),
        max_pixel=(int(res.maxx), int(res.maxy)), n_fail=int(res.nfail), n_warn=int(res.nwarn),
        n_pixels=int(n_pixels), fail_percent=fail_pct,
    )
    summary = (
        f"{res.nfail} of {n_pixels} pixels ({fail_pct:.3f}%) above {fail:g}, max error "
        f"{res.maxerror:.4f} at ({res.maxx}, {res.maxy}), PSNR {figures['psnr']:.2f} dB"
    )
    reasons = []
    if fail_pct > failpercent:
        reasons.append(f"more than {failpercent:g}% failing pixels")
    if hardfail is not None and res.maxerror > hardfail:
        reasons.append(f"max error above the hard limit {hardfail:g}")
    if reasons:
        return failed(f"{name}: FAIL ({' and '.join(reasons)}): {summary}", **figures)
    warned = warn_pct > warnpercent
    verdict = "PASS with warnings" if warned else "PASS"
    return Comparison(passed=True, warned=warned, message=f"{name}: {verdict}: {summary}", **figures)
