"""``fabkit deploy``: a C-mesh's deployment as files (frames, strip models, animation, report).

:func:`export_deployment` computes :func:`solver.deployment_path`, the strip model of
every frame (Def. 2.1, :mod:`fabkit.strip_model`), the strain of every strip along the
path (:func:`strain_report`, formulas in :mod:`fabkit.materials`) and writes, all or
nothing (:class:`solver.io.OutputFolder`), into one folder:

``collapsed.cmesh.json``, ``frames/F0000.cmesh.json`` ..., ``strips-deployed.ply``,
``strips-collapsed.ply``, ``deploy.mp4``, ``deploy.gif``, ``deploy.glb``, ``deploy.png``
(deployed and collapsed strips side by side) and ``deploy.json``.

``deploy.json`` keys: ``units``, ``method``, ``collapse`` (straight | circle),
``edge_length``, ``radius`` (null for straight), ``frames`` (count), ``t``,
``max_violation`` (relative to l), ``twist`` {``deployed``, ``per_frame``} (Eq. 2, mesh
units), ``hinges`` [{``node``, ``angle_collapsed_deg``, ``angle_deployed_deg``,
``range_deg``}], ``strips`` [{``id``, ``family``, ``twist_per_length``, ``max_stress``,
``ok``, ...}], ``material`` (null or its values); and ``strip_width``, ``frame_checks``,
``files``.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from solver import CMesh
from solver.deploy import DeploymentPath, Method, deployment_path
from solver.io import OutputFolder, dumps
from solver.kinematics import strip_curvatures, strip_neighbours, twist_per_length, twist_rates
from solver.units import unit_conversion

from .errors import FabricationError
from .materials import Material, bending_stress, torsion_stress, utilisation
from .strip_model import StripModel, strip_model

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

#: the files ``fabkit deploy`` owns in its output folder (stale ones are removed)
OWNED = (
    r"(collapsed\.cmesh\.json|strips-(deployed|collapsed)\.ply|deploy\.(mp4|gif|glb|png|json)"
    r"|frames/F\d{4}\.cmesh\.json)$"
)


@dataclass(frozen=True)
class StripStrain:
    """The strain of one strip along the deployment (stresses in MPa, ``None`` without material).

    ``twist_per_length`` is Eq. (2) / l^2 in the deployed state (1/mesh unit);
    ``max_twist_rate`` the largest angle of twist per length on the path (rad/mm);
    ``worst_frame`` the frame of the largest utilisation.
    """

    id: int
    family: int
    twist_per_length: float
    max_twist_rate: float
    max_bending: float | None
    max_torsion: float | None
    max_stress: float | None
    utilisation: float | None
    worst_frame: int | None
    worst_t: float | None
    ok: bool | None

    def to_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "family": self.family,
            "twist_per_length": self.twist_per_length,
            "max_twist_rate_per_mm": self.max_twist_rate,
            "max_stress": self.max_stress,
            "max_bending_stress": self.max_bending,
            "max_torsion_stress": self.max_torsion,
            "utilisation": self.utilisation,
            "worst_frame": self.worst_frame,
            "worst_t": self.worst_t,
            "ok": self.ok,
        }


def strain_report(
    path: DeploymentPath, material: Material | None, width: float
) -> list[StripStrain]:
    """Per strip: twist, and with a material the peak stresses over all frames.

    Parameters
    ----------
    path : the deployment (its frames share the topology of ``path.frames[0]``).
    material : thickness and moduli, or None (kinematics only).
    width : strip width b in the mesh's units.

    Curvature changes are taken relative to the collapsed frame (the strips' stress-free
    state); the twist rate relative to zero (collapsed strips are untwisted).
    """
    top = path.frames[0]
    f = unit_conversion(path.units, "mm")
    E = top.edges
    nb = strip_neighbours(top)
    TR = np.stack([twist_rates(m.vertices, np.asarray(m.normals), E) for m in path.frames]) / f
    last = path.frames[-1]
    tpl = twist_per_length(last.vertices, np.asarray(last.normals), E)
    k_in = np.zeros((len(path.frames), top.n_vertices, 2))
    k_out = np.zeros_like(k_in)
    if top.kind == "quad":
        for k, m in enumerate(path.frames):
            a, b = strip_curvatures(m.vertices, np.asarray(m.normals), nb)
            k_in[k], k_out[k] = a / f, b / f
        k_in = np.nan_to_num(k_in - k_in[:1])
        k_out = np.nan_to_num(k_out - k_out[:1])
    strips = top.strips if top.kind == "quad" else top.zigzag_strips(0)
    out: list[StripStrain] = []
    for s in strips:
        rate = np.abs(TR[:, s.edges]).max(axis=1)
        row = dict(
            id=int(s.id),
            family=int(s.family),
            twist_per_length=float(tpl[s.edges].mean()),
            max_twist_rate=float(rate.max()),
        )
        if material is None:
            out.append(StripStrain(**row, **_no_stress()))  # type: ignore[arg-type]
            continue
        col = 0 if top.kind != "quad" else s.family
        nodes = s.vertices
        sig = bending_stress(
            material,
            width * f,
            np.abs(k_out[:, nodes, col]).max(axis=1),
            np.abs(k_in[:, nodes, col]).max(axis=1),
        )
        tau = torsion_stress(material, rate)
        u = utilisation(material, sig, tau)
        w = int(np.argmax(u))
        out.append(
            StripStrain(
                **row,  # type: ignore[arg-type]
                max_bending=float(sig.max()),
                max_torsion=float(tau.max()),
                max_stress=float(u[w] * material.allowable),
                utilisation=float(u[w]),
                worst_frame=w,
                worst_t=float(path.t[w]),
                ok=bool(u[w] <= 1.0),
            )
        )
    return out


def _no_stress() -> dict[str, Any]:
    keys = ("max_bending", "max_torsion", "max_stress", "utilisation", "worst_frame")
    return {**dict.fromkeys(keys), "worst_t": None, "ok": None}


@dataclass(frozen=True)
class DeployExport:
    """What :func:`export_deployment` wrote: the path, the strain report, ``deploy.json``."""

    path: DeploymentPath
    strains: list[StripStrain]
    document: dict[str, Any]
    files: list[Path]

    @property
    def ok(self) -> bool:
        """False when a material was given and some strip exceeds its allowable stress."""
        return all(s.ok is not False for s in self.strains)


def deploy_document(
    path: DeploymentPath,
    strains: list[StripStrain],
    material: Material | None,
    width: float,
) -> dict[str, Any]:
    """The ``deploy.json`` document (module docstring lists the keys)."""
    d = path.to_dict()
    d["strips"] = [s.to_dict() for s in strains]
    d["material"] = None if material is None else material.to_dict()
    d["strip_width"] = width
    return d


def _check_options(frames: int, width: float | None, fps: float) -> None:
    if not (isinstance(frames, int) and frames >= 2):
        raise FabricationError(f"--frames must be an integer >= 2, got {frames!r}")
    if width is not None and not (math.isfinite(width) and width > 0):
        raise FabricationError(f"--width must be a positive length, got {width}")
    if not (math.isfinite(fps) and fps > 0):
        raise FabricationError(f"the frame rate must be positive, got {fps}")


def export_deployment(
    mesh: CMesh,
    out: str | os.PathLike[str],
    *,
    frames: int = 60,
    method: Method = "auto",
    width: float | None = None,
    material: Material | None = None,
    tol: float = 1e-6,
    fps: float = 20.0,
    inputs: Iterable[str | os.PathLike[str]] = (),
) -> DeployExport:
    """Compute the deployment of ``mesh`` and write its files into ``out`` (all or nothing).

    Parameters
    ----------
    mesh : a C-mesh (see :func:`solver.deployment_path`).
    out : output folder.
    frames, method, tol : as :func:`solver.deployment_path`.
    width : strip width in mesh units (default half the mean edge length).
    material : for the stresses (:func:`fabkit.materials.parse_material`), or None.
    fps : frames per second of the MP4, GIF and glTF animation.
    inputs : files that must not be overwritten.
    """
    _check_options(frames, width, fps)
    path = deployment_path(mesh, frames, method, tol=tol)
    models = [strip_model(f, width) for f in path.frames]
    w = models[0].width
    strains = strain_report(path, material, w)
    doc = deploy_document(path, strains, material, w)
    ins = tuple(inputs)
    names = [
        "collapsed.cmesh.json",
        "strips-deployed.ply",
        "strips-collapsed.ply",
        "deploy.mp4",
        "deploy.gif",
        "deploy.glb",
        "deploy.png",
        "deploy.json",
    ]
    doc["files"] = names + [f"frames/F{k:04d}.cmesh.json" for k in range(frames)]
    # one staging folder for everything, frames/ included, put in place in one step
    with OutputFolder(out, inputs=ins, owned=OWNED, error=FabricationError) as stage:
        _write_files(stage, path, models, fps)
        stage.write_json("deploy.json", doc)
        for k, frame in enumerate(path.frames):
            stage.write_text(f"frames/F{k:04d}.cmesh.json", dumps(frame))
    files = [Path(out) / n for n in doc["files"]]
    log.info("deploy: %d frames (%s) in %s", frames, path.method, out)
    return DeployExport(path, strains, doc, files)


def _write_files(
    stage: OutputFolder, path: DeploymentPath, models: list[StripModel], fps: float
) -> None:
    """Every output except ``deploy.json`` and the frames, into the staging folder."""
    from .animation import plot_deployment, render_frames, write_gif, write_glb, write_mp4

    collapsed = path.frames[0]
    meta = dict(collapsed.metadata)
    meta["collapse"] = {
        "kind": path.collapse,
        "edge_length": path.edge_length,
        "radius": path.radius,
    }
    stage.write_text("collapsed.cmesh.json", dumps(collapsed.with_metadata(**meta)))
    models[-1].write_ply(stage.path("strips-deployed.ply"))
    models[0].write_ply(stage.path("strips-collapsed.ply"))
    plot_deployment(models[-1], models[0], stage.path("deploy.png"))
    titles = [f"t = {t:.2f}" for t in path.t]
    images = render_frames(models, titles=titles)
    write_mp4(images, stage.path("deploy.mp4"), fps)
    write_gif(images, stage.path("deploy.gif"), fps)
    write_glb(models, stage.path("deploy.glb"), fps)
