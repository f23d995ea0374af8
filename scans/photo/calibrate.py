"""Camera calibration from ChArUco views: :func:`calibrate` (``fabkit photo calibrate``).

Per image the board's corners are found (:func:`scans.photo.detect.detect_board`),
matched to the board with ``board.matchImagePoints`` and passed to
``cv2.calibrateCameraExtended`` (pinhole, distortion k1, k2, p1, p2, k3).
Views with fewer than 6 corners or collinear corners are rejected; after a
first solve, views whose reprojection RMS exceeds 3 times the median (and
0.5 px) are rejected as outliers and the camera is solved again. The result
is refused (:class:`QualityError`) when it cannot be trusted: fewer than
``min_views`` views, corners covering less than ``min_coverage`` of an
8 x 6 grid over the frame (distortion is not determined where no corner
was), or an RMS above ``max_rms``.
"""

from __future__ import annotations

import io
import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from solver import FormatError
from solver.progress import progress

from .board import BoardSpec
from .camera import CAMERA_FORMAT, Camera, read_image
from .detect import MIN_CORNERS, detect_board
from .errors import PhotoError, QualityError

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
U8 = NDArray[np.uint8]

COVERAGE_GRID = (8, 6)


@dataclass(frozen=True)
class View:
    """One calibration image: whether it was used and why not."""

    image: str
    used: bool
    rms_px: float | None
    corners: int
    reason: str | None

    def to_dict(self) -> dict[str, Any]:
        return {
            "image": self.image,
            "used": self.used,
            "rms_px": self.rms_px,
            "corners": self.corners,
            "reason": self.reason,
        }


@dataclass(frozen=True)
class Calibration:
    """The result of :func:`calibrate`; :meth:`to_dict` is ``camera.json``.

    Attributes
    ----------
    camera : the intrinsics.
    rms_px : reprojection RMS over all used corners, px.
    views : per image, in the order given.
    board : the board used.
    coverage : fraction of the 8 x 6 grid cells over the frame holding a used corner.
    std : standard deviations of fx, fy, cx, cy, k1, k2, p1, p2, k3 from the solve.
    points : per used view, its (n, 2) corner pixels (for the coverage picture).
    """

    camera: Camera
    rms_px: float
    views: tuple[View, ...]
    board: BoardSpec
    coverage: float
    std: dict[str, float]
    points: tuple[FloatArray, ...]

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"format": CAMERA_FORMAT, "version": 1}
        d.update(self.camera.to_dict())
        d["rms_px"] = self.rms_px
        d["views"] = [v.to_dict() for v in self.views]
        b = self.board.to_dict()
        d["board"] = {k: b[k] for k in ("squares", "square", "marker", "dict", "legacy")}
        d["units"] = self.board.units
        d["coverage"] = self.coverage
        d["intrinsics_std"] = self.std
        d["focal_px"] = self.camera.focal
        return d

    def coverage_png(self) -> bytes:
        """The frame with every used corner (one colour per view) and the coverage grid."""
        return coverage_png(self)


def _solve(
    obj: list[FloatArray], img: list[FloatArray], size: tuple[int, int]
) -> tuple[float, FloatArray, FloatArray, list[float], FloatArray]:
    import cv2

    flags = 0
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    calib: Any = cv2.calibrateCameraExtended
    rms, K, D, rv, tv, std_in, _, per_view = calib(
        [o.astype(np.float32) for o in obj],
        [i.astype(np.float32) for i in img],
        size,
        None,
        None,
        flags=flags,
        criteria=crit,
    )
    errs = []
    for o, i, r, t in zip(obj, img, rv, tv, strict=True):
        p, _ = cv2.projectPoints(o, r, t, K, D)
        errs.append(float(np.sqrt(np.mean(np.sum((p.reshape(-1, 2) - i) ** 2, axis=1)))))
    del per_view
    return (
        float(rms),
        np.asarray(K, float),
        np.asarray(D, float).ravel(),
        errs,
        np.asarray(std_in, float).ravel(),
    )


def coverage(points: Sequence[FloatArray], size: tuple[int, int]) -> float:
    """Fraction of the cells of an 8 x 6 grid over the frame that hold at least one point."""
    gx, gy = COVERAGE_GRID
    w, h = size
    hit = np.zeros((gy, gx), dtype=bool)
    for p in points:
        if len(p):
            i = np.clip((p[:, 1] / h * gy).astype(int), 0, gy - 1)
            j = np.clip((p[:, 0] / w * gx).astype(int), 0, gx - 1)
            hit[i, j] = True
    return float(hit.mean())


def _load(images: Sequence[Any], names: Sequence[str] | None) -> tuple[list[U8], list[str]]:
    arrs: list[U8] = []
    labels: list[str] = []
    for k, im in enumerate(images):
        if isinstance(im, (str, os.PathLike)):
            arrs.append(read_image(im))
            labels.append(os.fspath(im))
        else:
            a = np.asarray(im)
            if a.ndim != 2 or a.dtype != np.uint8:
                raise PhotoError(f"image {k} must be an 8-bit grey (h, w) array")
            arrs.append(a)
            labels.append(names[k] if names else f"<image {k}>")
    return arrs, labels


def _views(
    arrs: list[U8], labels: list[str], spec: BoardSpec
) -> tuple[list[FloatArray], list[FloatArray], list[int], dict[int, str], dict[int, int]]:
    """Per usable image its board points (object, image) and index; why the others are not."""
    b = spec.cv_board()
    obj: list[FloatArray] = []
    img: list[FloatArray] = []
    slot: list[int] = []
    reasons: dict[int, str] = {}
    counts: dict[int, int] = {}
    for k, (a, n) in enumerate(progress(list(zip(arrs, labels, strict=True)), desc="boards")):
        bv = detect_board(a, spec, n, required=False)
        counts[k] = 0 if bv is None else bv.n
        if bv is None:
            reasons[k] = "no board found"
        elif bv.n < MIN_CORNERS:
            reasons[k] = f"only {bv.n} ChArUco corners (need {MIN_CORNERS})"
        elif b.checkCharucoCornersCollinear(bv.ids.astype(np.int32).reshape(-1, 1)):
            reasons[k] = "the corners found are collinear"
        else:
            o, i = b.matchImagePoints(
                bv.corners.astype(np.float32).reshape(-1, 1, 2),
                bv.ids.astype(np.int32).reshape(-1, 1),
            )
            obj.append(np.asarray(o, np.float64).reshape(-1, 3))
            img.append(np.asarray(i, np.float64).reshape(-1, 2))
            slot.append(k)
    return obj, img, slot, reasons, counts


def calibrate(
    images: Sequence[Any],
    *,
    board: BoardSpec | None = None,
    names: Sequence[str] | None = None,
    min_views: int = 6,
    min_coverage: float = 0.5,
    max_rms: float = 1.0,
) -> Calibration:
    """Calibrate a camera from photos of a ChArUco board.

    Parameters
    ----------
    images : paths or 8-bit grey (h, w) arrays, all of one resolution.
    board : the board photographed (default 9 x 6, 30 mm squares, 22 mm markers, 5X5_100).
    names : names of array images in messages and ``views``.
    min_views, min_coverage, max_rms : when the calibration is refused.

    Raises
    ------
    FormatError : an unreadable image, images of different sizes, the wrong
        board (pattern, size, layout), or no board in any image.
    QualityError : the calibration cannot be trusted (see the module docstring).
    """
    spec = board or BoardSpec()
    if len(images) == 0:
        raise PhotoError("no images to calibrate from")
    arrs, labels = _load(images, names)
    size = (int(arrs[0].shape[1]), int(arrs[0].shape[0]))
    for a, n in zip(arrs, labels, strict=True):
        if (a.shape[1], a.shape[0]) != size:
            raise FormatError(
                n,
                f"is {a.shape[1]} x {a.shape[0]}, the first image {size[0]} x {size[1]}: "
                "calibrate one resolution at a time",
            )
    obj, img, slot, reasons, counts = _views(arrs, labels, spec)
    if not slot:
        raise FormatError(
            labels[0],
            f"no {spec.describe()} board with {MIN_CORNERS} or more "
            f"corners in any of the {len(arrs)} images",
        )
    if len(slot) < 3:
        raise QualityError(
            f"only {len(slot)} of {len(arrs)} images show the board well enough; a calibration "
            f"needs at least {max(3, min_views)} views"
        )
    rms, K, D, errs, std = _solve(obj, img, size)
    med = float(np.median(errs))
    bad = [j for j, e in enumerate(errs) if e > max(3.0 * med, 0.5)]
    if bad and len(slot) - len(bad) >= 3:
        for j in bad:
            reasons[slot[j]] = (
                f"reprojection rms {errs[j]:.2f} px, over 3 x the median {med:.2f} px"
            )
        keep = [j for j in range(len(slot)) if j not in bad]
        obj, img, slot = [obj[j] for j in keep], [img[j] for j in keep], [slot[j] for j in keep]
        rms, K, D, errs, std = _solve(obj, img, size)
    cov = coverage(img, size)
    per = dict(zip(slot, errs, strict=True))
    views = tuple(
        View(labels[k], k in per, per.get(k), counts.get(k, 0), reasons.get(k))
        for k in range(len(arrs))
    )
    names_std = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
    cal = Calibration(
        Camera(size, K, D[:5]),
        rms,
        views,
        spec,
        cov,
        {n: float(s) for n, s in zip(names_std, std[: len(names_std)], strict=True)},
        tuple(img),
    )
    _refuse_untrusted(
        cal, len(arrs), min_views=min_views, min_coverage=min_coverage, max_rms=max_rms
    )
    log.info(
        "calibrated from %d of %d views: rms %.3f px, f = %.1f px, coverage %.0f %%",
        len(slot),
        len(arrs),
        rms,
        cal.camera.focal,
        100 * cov,
    )
    return cal


def _refuse_untrusted(
    cal: Calibration, n: int, *, min_views: int, min_coverage: float, max_rms: float
) -> None:
    used = sum(v.used for v in cal.views)
    if used < min_views:
        raise QualityError(
            f"only {used} of {n} views usable (need {min_views}): take more photos of the board"
        )
    if cal.coverage < min_coverage:
        raise QualityError(
            f"the board's corners cover only {cal.coverage:.0%} of the frame (need "
            f"{min_coverage:.0%}): photograph the board near the edges and corners of the frame too"
        )
    if not cal.rms_px <= max_rms:
        raise QualityError(
            f"reprojection rms {cal.rms_px:.2f} px over {max_rms} px: blurred photos, a board "
            "that is not flat, or a zoom/focus change between photos"
        )


def coverage_png(cal: Calibration) -> bytes:
    """PNG: the used corners over the frame, one colour per view, and the coverage cells."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    w, h = cal.camera.image_size
    fig = Figure(figsize=(8.0, 8.0 * h / w + 0.6))
    ax = fig.add_axes((0.06, 0.08, 0.9, 0.84))
    gx, gy = COVERAGE_GRID
    hit = np.zeros((gy, gx), dtype=bool)
    for p in cal.points:
        i = np.clip((p[:, 1] / h * gy).astype(int), 0, gy - 1)
        j = np.clip((p[:, 0] / w * gx).astype(int), 0, gx - 1)
        hit[i, j] = True
    for i in range(gy):
        for j in range(gx):
            ax.add_patch(
                Rectangle(
                    (j * w / gx, i * h / gy),
                    w / gx,
                    h / gy,
                    facecolor="#e8f4e8" if hit[i, j] else "#f8e0e0",
                    edgecolor="0.8",
                    linewidth=0.5,
                )
            )
    cmap = matplotlib.colormaps["tab20"]
    for k, p in enumerate(cal.points):
        ax.plot(p[:, 0], p[:, 1], ".", ms=2.5, color=cmap(k % 20))
    ax.set_xlim(0, w)
    ax.set_ylim(h, 0)
    ax.set_aspect("equal")
    used = sum(v.used for v in cal.views)
    ax.set_title(
        f"{used} of {len(cal.views)} views, rms {cal.rms_px:.3f} px, coverage "
        f"{cal.coverage:.0%} (green cells hold corners)",
        fontsize=9,
    )
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    return buf.getvalue()


def write_calibration(
    cal: Calibration,
    path: str | os.PathLike[str],
    coverage_path: str | os.PathLike[str] | None = None,
    inputs: Sequence[str | os.PathLike[str]] = (),
) -> list[Path]:
    """Write ``camera.json`` and the coverage picture (``<stem>-coverage.png`` beside it).

    The images in ``views`` are named relative to the folder of ``camera.json``.
    """
    import json

    from solver.io import atomic_write, refuse_inputs

    from .report import relative_path

    p = Path(path)
    cp = Path(coverage_path) if coverage_path else p.with_name(p.stem + "-coverage.png")
    refuse_inputs([p, cp], inputs, FormatError)
    png = cal.coverage_png()
    doc = cal.to_dict()
    doc["views"] = [{**v, "image": relative_path(v["image"], p.parent)} for v in doc["views"]]
    text = json.dumps(doc, indent=2, allow_nan=False) + "\n"
    with atomic_write(cp, "wb") as fh:
        fh.write(png)
    with atomic_write(p) as fh:
        fh.write(text)
    return [p, cp]
