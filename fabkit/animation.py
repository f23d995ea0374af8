"""Animations of a deployment: pictures rendered off-screen, MP4, GIF and glTF 2.0 (.glb).

* :func:`render_frames` draws every frame's strip model with matplotlib's Agg backend
  (no display needed), one figure reused, fixed axes so the motion is not rescaled.
* :func:`write_mp4` (OpenCV ``VideoWriter``, fourcc ``mp4v``) and :func:`write_gif`
  (Pillow; GIF frame durations are in milliseconds) write the pictures.
* :func:`write_glb` writes one mesh whose morph targets are the frames, with an
  animation driving the node's ``weights`` (the layout of Khronos' "SimpleMorph"
  sample): target k is frame k minus the base (frame 0), and at time ``k / fps`` the
  weights are one-hot at k, interpolated linearly in between.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from solver.progress import progress

from .errors import FabricationError
from .strip_model import FAMILY_RGB, StripModel, draw_model, save_strip_figure

Image = NDArray[np.uint8]


def _limits(models: Sequence[StripModel]) -> float:
    """Half the side of a cube, centred at the origin, holding every centred frame."""
    r = 0.0
    for m in models:
        P = m.vertices - m.vertices.mean(axis=0)
        r = max(r, float(np.abs(P).max()))
    return r


def render_frames(
    models: Sequence[StripModel],
    *,
    size: tuple[int, int] = (640, 480),
    titles: Sequence[str] | None = None,
    elev: float = 30.0,
    azim: float = -60.0,
) -> list[Image]:
    """RGB pictures ``(h, w, 3)`` uint8 of the strip models, one per frame.

    Every frame is centred at its centroid and the axes are fixed to the cube that
    holds all of them, so the pictures show the motion at one scale.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    if not models:
        raise FabricationError("nothing to render: no frames")
    w, h = size
    dpi = 100
    fig = plt.figure(figsize=(w / dpi, h / dpi), dpi=dpi)
    fig.subplots_adjust(0, 0, 1, 1)
    ax = fig.add_subplot(projection="3d")
    r = _limits(models)
    ax.set_xlim(-r, r)
    ax.set_ylim(-r, r)
    ax.set_zlim(-r, r)
    ax.set_box_aspect((1, 1, 1), zoom=1.5)
    ax.set_axis_off()
    ax.view_init(elev=elev, azim=azim)
    poly = draw_model(ax, models[0], hinges=False)
    lines = Line3DCollection(models[0].hinges, colors="k", linewidths=0.5)
    ax.add_collection3d(lines)
    title = fig.text(0.5, 0.95, "", ha="center")
    out: list[Image] = []
    for k, m in enumerate(progress(models, total=len(models), desc="rendering")):
        c = m.vertices.mean(axis=0)  # each frame centred: the motion, not its drift
        poly.set_verts(m.quads - c)
        lines.set_segments(m.hinges - c)
        title.set_text(titles[k] if titles is not None else "")
        fig.canvas.draw()
        buf = np.asarray(fig.canvas.buffer_rgba())  # type: ignore[attr-defined]
        out.append(np.ascontiguousarray(buf[..., :3]))
    plt.close(fig)
    return out


def write_mp4(images: Sequence[Image], path: str | os.PathLike[str], fps: float = 20.0) -> Path:
    """MP4 (MPEG-4 part 2, fourcc ``mp4v``) of the pictures with OpenCV.

    Written in place (OpenCV picks the container from the name): write into an
    :class:`solver.io.OutputFolder` staging path for an all-or-nothing output.
    """
    import cv2

    if not images:
        raise FabricationError("no pictures to write")
    h, w = images[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"mp4v"), float(fps), (w, h))
    if not writer.isOpened():
        raise FabricationError(f"{path}: OpenCV cannot write MP4 (mp4v) here")
    try:
        for im in images:
            writer.write(np.ascontiguousarray(im[..., ::-1]))  # RGB -> BGR
    finally:
        writer.release()
    return Path(path)


def write_gif(
    images: Sequence[Image],
    path: str | os.PathLike[str],
    fps: float = 20.0,
    *,
    scale: float = 0.5,
) -> Path:
    """Looping GIF preview (Pillow); ``scale`` shrinks the pictures for the web."""
    from PIL import Image as PILImage

    if not images:
        raise FabricationError("no pictures to write")
    frames = [PILImage.fromarray(im) for im in images]
    if scale != 1.0:
        w, h = frames[0].size
        size = (max(1, round(w * scale)), max(1, round(h * scale)))
        frames = [f.resize(size, PILImage.Resampling.LANCZOS) for f in frames]
    frames = [f.quantize(colors=128, method=PILImage.Quantize.MEDIANCUT) for f in frames]
    frames[0].save(
        str(path),
        format="GIF",
        save_all=True,
        append_images=frames[1:],
        duration=max(20, round(1000.0 / fps)),  # milliseconds per frame
        loop=0,
        disposal=2,
    )
    return Path(path)


class _Blob:
    """The binary buffer of a glTF file: 4-byte aligned views, accessors beside them."""

    def __init__(self) -> None:
        self.data = bytearray()
        self.views: list[Any] = []
        self.accessors: list[Any] = []

    def add(self, arr: NDArray[Any], kind: str, component: int, target: int | None) -> int:
        import pygltflib

        while len(self.data) % 4:
            self.data.append(0)
        raw = np.ascontiguousarray(arr).tobytes()
        self.views.append(
            pygltflib.BufferView(
                buffer=0, byteOffset=len(self.data), byteLength=len(raw), target=target
            )
        )
        self.data.extend(raw)
        flat = arr.reshape(len(arr), -1)
        lo: list[float]
        hi: list[float]
        if np.issubdtype(arr.dtype, np.integer):
            lo, hi = [int(flat.min())], [int(flat.max())]
        else:
            lo = [float(x) for x in flat.min(axis=0)]
            hi = [float(x) for x in flat.max(axis=0)]
        self.accessors.append(
            pygltflib.Accessor(
                bufferView=len(self.views) - 1,
                componentType=component,
                count=len(arr),
                type=kind,
                min=lo,
                max=hi,
            )
        )
        return len(self.accessors) - 1


def write_glb(
    models: Sequence[StripModel],
    path: str | os.PathLike[str],
    fps: float = 20.0,
    *,
    times: Sequence[float] | None = None,
) -> Path:
    """glTF 2.0 binary: the strips of frame 0 with one morph target per frame, animated.

    Parameters
    ----------
    models : the strip model of every frame (same topology).
    fps : frames per second of the animation (frame k at ``k / fps`` s) unless ``times``.
    """
    import pygltflib
    from pygltflib import ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER, FLOAT, UNSIGNED_INT

    if not models:
        raise FabricationError("no frames for the glTF animation")
    base = models[0].vertices
    nf = len(models)
    blob = _Blob()
    pos = blob.add(base.astype(np.float32), "VEC3", FLOAT, ARRAY_BUFFER)
    col = blob.add(
        (FAMILY_RGB[np.repeat(models[0].family % 3, 4)] / 255.0).astype(np.float32),
        "VEC3",
        FLOAT,
        ARRAY_BUFFER,
    )
    idx = blob.add(
        models[0].triangles.reshape(-1).astype(np.uint32),
        "SCALAR",
        UNSIGNED_INT,
        ELEMENT_ARRAY_BUFFER,
    )
    targets = []
    for m in models:
        if m.vertices.shape != base.shape:
            raise FabricationError("every frame of the animation needs the same strips")
        d = (m.vertices - base).astype(np.float32)
        targets.append(pygltflib.Attributes(POSITION=blob.add(d, "VEC3", FLOAT, ARRAY_BUFFER)))
    t = np.asarray(times if times is not None else np.arange(nf) / fps, dtype=np.float32)
    if t.shape != (nf,):
        raise FabricationError(f"`times` must have one entry per frame ({nf})")
    t_in = blob.add(t, "SCALAR", FLOAT, None)
    w_out = blob.add(np.eye(nf, dtype=np.float32).reshape(-1), "SCALAR", FLOAT, None)
    prim = pygltflib.Primitive(
        attributes=pygltflib.Attributes(POSITION=pos, COLOR_0=col),
        indices=idx,
        material=0,
        targets=targets,
    )
    gltf = _document(prim, nf, t_in, w_out, blob)
    gltf.set_binary_blob(bytes(blob.data))
    data = b"".join(gltf.save_to_bytes())
    from solver.io import atomic_write

    with atomic_write(path, "wb") as fh:
        fh.write(data)
    return Path(path)


def _document(prim: Any, nf: int, t_in: int, w_out: int, blob: _Blob) -> Any:
    """The glTF document: one node, its morphing mesh, a material and the animation."""
    import pygltflib

    weights = [0.0] * nf
    weights[-1] = 1.0  # a viewer without animations shows the deployed state
    return pygltflib.GLTF2(
        asset=pygltflib.Asset(generator="fabkit deploy", version="2.0"),
        scene=0,
        scenes=[pygltflib.Scene(nodes=[0])],
        nodes=[pygltflib.Node(mesh=0, name="strips")],
        meshes=[
            pygltflib.Mesh(
                name="strip arrangement",
                primitives=[prim],
                weights=weights,
                extras={"targetNames": [f"F{k:04d}" for k in range(nf)]},
            )
        ],
        materials=[
            pygltflib.Material(
                name="strip",
                doubleSided=True,
                pbrMetallicRoughness=pygltflib.PbrMetallicRoughness(
                    baseColorFactor=[1.0, 1.0, 1.0, 1.0], metallicFactor=0.0, roughnessFactor=0.8
                ),
            )
        ],
        animations=[
            pygltflib.Animation(
                name="deploy",
                samplers=[pygltflib.AnimationSampler(input=t_in, output=w_out)],
                channels=[
                    pygltflib.AnimationChannel(
                        sampler=0,
                        target=pygltflib.AnimationChannelTarget(node=0, path="weights"),
                    )
                ],
            )
        ],
        accessors=blob.accessors,
        bufferViews=blob.views,
        buffers=[pygltflib.Buffer(byteLength=len(blob.data))],
    )


def scale_bar_length(extent: float) -> float:
    """A round length (1, 2 or 5 times a power of ten) of about a fifth of ``extent``."""
    if not (np.isfinite(extent) and extent > 0):
        raise FabricationError(f"the picture's extent must be a positive length, got {extent}")
    raw = extent / 5.0
    p = 10.0 ** np.floor(np.log10(raw))
    return float(max(m * p for m in (1.0, 2.0, 5.0) if m * p <= raw))


def plan_view(model: StripModel) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The quads ``(e, 4, 2)`` in the best-fit plane of ``model`` (a collapsed state is flat).

    Returns the 2-D quads and the plane's axes ``(2, 3)`` (principal directions, the
    first along the longest extent), so lengths in the picture are true lengths.
    """
    P = model.vertices
    c = P.mean(axis=0)
    axes = np.linalg.svd(P - c, full_matrices=False)[2][:2]
    Q = (model.quads - c) @ axes.T
    return Q, axes


def plot_deployment(
    deployed: StripModel, collapsed: StripModel, path: str | os.PathLike[str], *, dpi: int = 110
) -> Path:
    """deploy.png: the deployed strips in 3D beside the collapsed state in plan, with a scale bar.

    The collapsed state (Def. 2.2) lies in a plane, so it is drawn in that plane with
    equal axes (true lengths) and a scale bar in the mesh's units; its strips lie on
    top of each other, so the plan shows the collapsed curve and its width.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection

    from .preview import frame_3d

    fig = plt.figure(figsize=(11.0, 5.0))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    draw_model(ax, deployed)
    frame_3d(ax, deployed.vertices)
    ax.set_title("deployed")
    ax2 = fig.add_subplot(1, 2, 2)
    Q, _ = plan_view(collapsed)
    face = FAMILY_RGB[collapsed.family % 3] / 255.0
    ax2.add_collection(
        PolyCollection(list(Q), facecolors=face, edgecolors=(0.2, 0.2, 0.2), linewidths=0.2)
    )
    lo, hi = Q.reshape(-1, 2).min(axis=0), Q.reshape(-1, 2).max(axis=0)
    span = float(max(hi - lo))
    pad = 0.08 * span
    ax2.set_xlim(lo[0] - pad, hi[0] + pad)
    ax2.set_ylim(lo[1] - 3 * pad, hi[1] + pad)
    ax2.set_aspect("equal")
    bar = scale_bar_length(span)
    x0, y0 = lo[0], lo[1] - 2 * pad
    ax2.plot([x0, x0 + bar], [y0, y0], color="k", linewidth=3, solid_capstyle="butt")
    ax2.text(x0 + bar / 2, y0 + 0.3 * pad, f"{bar:g} {collapsed.units}", ha="center", va="bottom")
    ax2.set_axis_off()
    ax2.set_title("collapsed (plan, true lengths)")
    return save_strip_figure(fig, deployed, path, dpi)
