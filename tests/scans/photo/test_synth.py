"""The renderer behind the synthetic photos, checked against closed forms and OpenCV."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from scans.photo import BoardSpec, SynthCamera, synthesize
from scans.photo.synth import board_texture, fill_centres, look_at, render_plane


def test_rays_invert_the_projection() -> None:
    cam = SynthCamera()
    rng = np.random.default_rng(0)
    X = np.column_stack([rng.uniform(-0.45, 0.45, 500), rng.uniform(-0.3, 0.3, 500), np.ones(500)])
    px = cam.project(X)
    xu, yu = cam.rays(px[:, 0], px[:, 1])
    assert np.abs(xu - X[:, 0]).max() < 1e-9 and np.abs(yu - X[:, 1]).max() < 1e-9
    # OpenCV's model with the same coefficients projects to the same pixels
    p2, _ = cv2.projectPoints(X, np.zeros(3), np.zeros(3), cam.matrix, cam.dist)
    assert np.abs(p2.reshape(-1, 2) - px).max() < 1e-9


def test_fill_centres_is_point_sampling() -> None:
    sq = np.array([[0.2, 0.2], [1.2, 0.2], [1.2, 0.7], [0.2, 0.7]])
    m = fill_centres([sq], (10, 20), np.array([0.0, 0.0]), 0.1)
    assert m.sum() == 10 * 5  # centres 0.25..1.15 by 0.7 x 0.25..0.65
    ring = [sq, (sq - 0.7) * 0.4 + 0.7]  # a hole 0.5..0.9 x 0.5..0.7: 4 x 2 centres (even-odd)
    assert fill_centres(ring, (10, 20), np.array([0.0, 0.0]), 0.1).sum() == 50 - 8


def test_frontal_board_matches_opencv_drawing() -> None:
    """The renderer's board, seen square-on without distortion, is OpenCV's own drawing."""
    spec = BoardSpec()
    px_mm = 4.0
    w, h = int(spec.size[0] * px_mm), int(spec.size[1] * px_mm)
    Z = 1000.0
    cam = SynthCamera((w, h), Z * px_mm, Z * px_mm, w / 2 - 0.5, h / 2 - 0.5, 0.0, 0.0)
    c = np.array([spec.size[0] / 2, spec.size[1] / 2, 0.0])
    pose = look_at(c + [0, 0, -Z], c, np.array([0.0, -1.0, 0.0]))
    img = render_plane(cam, pose, [board_texture(spec)], ss=3)
    ref = spec.cv_board().generateImage((w, h), marginSize=0, borderBits=1).astype(float)
    ref = 28.0 + (228.0 - 28.0) * ref / 255.0
    diff = np.abs(img - ref)
    assert np.mean(diff > 100) < 0.01  # only edge pixels (anti-aliased vs hard) differ
    assert np.median(diff) < 1.0


def test_synthesize_calibration_truth() -> None:
    cam = dataclasses.replace(SynthCamera().scaled(480, 320))
    syn = synthesize("calibration", views=2, camera=cam, seed=1, ss=1)
    assert len(syn.images) == 2 and syn.images[0].shape == (320, 480)
    v = syn.truth["views"][0]
    assert len(v["corners"]) > 20
    assert syn.truth["camera"]["dist_coeffs"] == [-0.12, 0.05, 0.0, 0.0, 0.0]
    with pytest.raises(ValueError, match="scene"):
        synthesize("nothing")


def test_a_wall_hides_half_a_marker() -> None:
    """A wall between the camera and a square, over exactly its left half, hides half its
    samples (closed form) and shows its grey there; the square's own walls never hide it."""
    from scans.photo.synth import Texture, render_squares, render_walls

    cam = SynthCamera((200, 200), 400.0, 400.0, 99.5, 99.5, 0.0, 0.0)
    pose = np.eye(4)  # looking along +z from the origin
    pose[:3, 3] = [0.0, 0.0, 0.0]
    centre = np.array([[0.0, 0.0, 100.0]])
    right, up = np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, -1.0, 0.0]])  # printed face to -z
    f32 = np.float32
    white = Texture(np.full((4, 4), 255.0, f32), np.ones((4, 4), f32), 10.0, origin=(-20.0, -20.0))
    # the wall at z = 50 covers x < 0 over the square's whole height as the camera sees it
    # (the square spans |x|, |y| <= 10 at z = 100, i.e. |x|, |y| <= 5 at z = 50)
    wall = np.array(
        [[[-20.0, -20.0, 50.0], [0.0, -20.0, 50.0], [0.0, 20.0, 50.0], [-20.0, 20.0, 50.0]]]
    )
    bg = np.zeros((200, 200))
    img, depth, owner = render_walls(cam, pose, bg, wall, ss=4)
    assert np.isfinite(depth).any() and np.allclose(depth[np.isfinite(depth)], 50.0)
    hidden: dict[int, float] = {}
    nodes = np.array([[5, 6]])  # the wall belongs to other nodes
    out = render_squares(
        cam,
        pose,
        img,
        centre,
        right,
        up,
        10.0,
        [white],
        ss=4,
        walls=(depth, owner, nodes),
        hidden=hidden,
    )
    assert hidden[0] == pytest.approx(0.5, abs=0.02)
    # the square shows right of the image centre only: 255 there, the wall's grey left of it
    assert out[99, 130] == pytest.approx(255.0) and out[99, 70] < 200.0
    assert out[99, 70] == pytest.approx(img[99, 70])
    # the same wall as one of the square's own walls (node 0) hides nothing
    hidden2: dict[int, float] = {}
    render_squares(
        cam,
        pose,
        img,
        centre,
        right,
        up,
        10.0,
        [white],
        ss=4,
        walls=(depth, owner, np.array([[0, 6]])),
        hidden=hidden2,
    )
    assert hidden2 == {}
