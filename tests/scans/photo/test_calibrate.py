"""Camera calibration on synthetic views with a known camera; refusals and bad inputs."""

from __future__ import annotations

import json
from typing import Any

import cv2
import numpy as np
import pytest

from scans.photo import BoardSpec, QualityError, calibrate
from scans.photo.detect import detect_board
from scans.photo.scenes import synthesize_calibration
from scans.photo.synth import SynthCamera

fabkit_cli = pytest.importorskip("fabkit.cli")


def test_calibration_recovers_the_camera(calib_set: Any) -> None:
    d, syn, cam = calib_set
    cal = calibrate([d / n for n in syn.names])
    K = cal.camera.matrix
    assert cal.rms_px < 0.3
    assert K[0, 0] / cam.fx - 1 == pytest.approx(0, abs=3e-3)  # 800 px images: 0.3 %
    assert K[1, 1] / cam.fy - 1 == pytest.approx(0, abs=3e-3)
    # the principal point within 4 of the solve's own standard deviations (a few px here)
    assert abs(K[0, 2] - cam.cx) < 4 * cal.std["cx"] and abs(K[1, 2] - cam.cy) < 4 * cal.std["cy"]
    assert cal.std["cx"] < 3.0 and cal.std["cy"] < 3.0
    # the lens: distortion of a point at the frame's corner, truth vs calibrated
    x = np.array([[0.3, 0.2]])
    r2 = float((x**2).sum())
    want = x * (1 + cam.k1 * r2 + cam.k2 * r2 * r2)
    k1, k2, p1, p2, k3 = cal.camera.dist
    got = x * (1 + k1 * r2 + k2 * r2**2 + k3 * r2**3)
    assert np.abs(got - want).max() * cam.fx < 0.5  # px
    assert all(v.used for v in cal.views)  # the steep view (65-70 deg) too
    assert cal.coverage >= 0.5


def test_corners_match_the_truth_steep_and_occluded(calib_set: Any) -> None:
    _, syn, _ = calib_set
    errs, steep = [], []
    for img, tv in zip(syn.images, syn.truth["views"], strict=True):
        bv = detect_board(img, BoardSpec(), required=False)
        assert bv is not None
        e = [
            c - np.array(tv["corners"][str(i)])
            for i, c in zip(bv.ids, bv.corners, strict=True)
            if str(i) in tv["corners"]
        ]
        errs.extend(e)
        if tv["tilt_deg"] > 60:
            steep.extend(e)
    err = np.linalg.norm(np.array(errs), axis=1)
    assert np.sqrt(np.mean(err**2)) < 0.25
    assert len(steep) >= 10 and np.max(np.linalg.norm(steep, axis=1)) < 1.0
    # corners under the blobs are dropped (asymmetric), not returned off by pixels
    assert err.max() < 1.0


def test_cli_writes_camera_json(calib_set: Any, tmp_path: Any) -> None:
    d, syn, cam = calib_set
    out = tmp_path / "camera.json"
    rc = fabkit_cli.main(
        ["-q", "photo", "calibrate", *[str(d / n) for n in syn.names], "-o", str(out)]
    )
    assert rc == 0
    doc = json.loads(out.read_text())
    for k in ("image_size", "camera_matrix", "dist_coeffs", "rms_px", "views", "board", "units"):
        assert k in doc
    assert doc["image_size"] == [800, 533] and len(doc["dist_coeffs"]) == 5
    assert set(doc["views"][0]) == {"image", "used", "rms_px", "corners", "reason"}
    # the images named relative to camera.json's folder (given as absolute paths)
    for v, n in zip(doc["views"], syn.names, strict=True):
        assert not v["image"].startswith("/")
        assert (tmp_path / v["image"]).resolve() == (d / n).resolve()
    assert doc["board"] == {
        "squares": [9, 6],
        "square": 30.0,
        "marker": 22.0,
        "dict": "5X5_100",
        "legacy": False,
    }
    assert (tmp_path / "camera-coverage.png").read_bytes()[:4] == b"\x89PNG"


def test_refuses_untrusted_calibration(calib_set: Any, tmp_path: Any, capsys: Any) -> None:
    d, syn, _ = calib_set
    out = tmp_path / "camera.json"
    imgs = [str(d / n) for n in syn.names[:4]]
    rc = fabkit_cli.main(["photo", "calibrate", *imgs, "-o", str(out)])
    err = capsys.readouterr().err
    assert rc == 1 and "views usable" in err and not out.exists()
    with pytest.raises(QualityError, match="cover only"):
        calibrate(list(syn.images[:4]), min_views=3, min_coverage=0.95)


def test_rejected_views_and_bad_inputs(calib_set: Any, tmp_path: Any, capsys: Any) -> None:
    d, syn, _ = calib_set
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((533, 800), 128, np.uint8))
    noisy = tmp_path / "noise.png"
    cv2.imwrite(str(noisy), np.random.default_rng(0).integers(0, 255, (533, 800)).astype(np.uint8))
    cal = calibrate([*[d / n for n in syn.names], noisy])
    v = cal.views[-1]
    assert not v.used and v.reason == "no board found"
    for bad, what in ((blank, "blank"), (tmp_path / "none.png", "no such image")):
        rc = fabkit_cli.main(
            [
                "-q",
                "photo",
                "calibrate",
                str(d / syn.names[0]),
                str(bad),
                "-o",
                str(tmp_path / "c.json"),
            ]
        )
        err = capsys.readouterr().err.strip()
        assert rc == 2 and what in err and str(bad) in err and len(err.splitlines()) == 1
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), syn.images[0][::2, ::2])
    rc = fabkit_cli.main(
        ["photo", "calibrate", str(d / syn.names[0]), str(small), "-o", str(tmp_path / "c.json")]
    )
    assert rc == 2 and "one resolution" in capsys.readouterr().err
    assert not (tmp_path / "c.json").exists()


def test_wrong_board_and_legacy_pattern_are_named(tmp_path: Any) -> None:
    cam = SynthCamera().scaled(800, 533)
    legacy = synthesize_calibration(
        views=1, camera=cam, board=BoardSpec(legacy=True), seed=1, occlusions=0, ss=2
    )
    with pytest.raises(ValueError, match="legacy .* pass --legacy"):
        detect_board(legacy.images[0], BoardSpec(), "legacy.png")
    # a 7 x 5 board read as the default 9 x 6 (its markers 0..16 sit elsewhere)
    other = synthesize_calibration(
        views=1, camera=cam, board=BoardSpec((7, 5)), seed=2, occlusions=0, ss=2
    )
    with pytest.raises(ValueError, match="do not sit where"):
        detect_board(other.images[0], BoardSpec(), "other.png")
    bigger = synthesize_calibration(
        views=1, camera=cam, board=BoardSpec((7, 5)), seed=2, occlusions=0, ss=2
    )
    with pytest.raises(ValueError, match="board is larger"):
        detect_board(bigger.images[0], BoardSpec((5, 4)), "bigger.png")
