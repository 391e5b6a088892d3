"""Coarser meshes for rendering on the CPU.

Metaworld's Sawyer arm is drawn from 68k triangles; through llvmpipe (MuJoCo's software
OpenGL when there is no GPU) drawing them is most of a 64 px frame's cost, though at that
size a triangle is far smaller than a pixel. `coarse_render_model` returns a copy of the
model whose meshes are simplified by vertex clustering: vertices in the same grid cell
are merged into one, and triangles that collapse or repeat are dropped. Only the copy
given to the renderer changes; physics keeps the original model.
"""

from __future__ import annotations

import copy

import mujoco
import numpy as np

# Grid cell per pixel of frame width: the corner cameras see about 0.8 m of the scene
# across, so a 64 px frame has ~1.2 cm pixels and a 1 cm cell changes ~1% of its pixels
# by more than 30 of 255 (tests/test_envs.py bounds the difference).
_CELL_METRES_TIMES_PIXELS = 0.64


def cell_for_frame_size(frame_size: int) -> float:
    """Clustering cell (metres) that stays below a pixel's footprint at this frame size."""
    return _CELL_METRES_TIMES_PIXELS / frame_size


def coarse_render_model(model: mujoco.MjModel, cell: float) -> mujoco.MjModel:
    """A copy of `model` with every mesh clustered on a grid of `cell` metres."""
    if cell <= 0:
        raise ValueError(f"cell must be positive, got {cell}")
    coarse = copy.copy(model)  # MjModel's copy is a full copy of its arrays
    for mesh in range(coarse.nmesh):
        first_vert, n_verts = coarse.mesh_vertadr[mesh], coarse.mesh_vertnum[mesh]
        first_face, n_faces = coarse.mesh_faceadr[mesh], coarse.mesh_facenum[mesh]
        faces_block = slice(first_face, first_face + n_faces)
        cells = np.floor(coarse.mesh_vert[first_vert : first_vert + n_verts] / cell)
        _, representative, cell_of_vertex = np.unique(
            cells.astype(np.int64), axis=0, return_index=True, return_inverse=True
        )
        # Face indices are local to the mesh; each vertex becomes its cell's first vertex.
        faces = representative[cell_of_vertex.ravel()][coarse.mesh_face[faces_block]]
        distinct = (
            (faces[:, 0] != faces[:, 1])
            & (faces[:, 1] != faces[:, 2])
            & (faces[:, 0] != faces[:, 2])
        )
        _, first_of_each = np.unique(np.sort(faces, axis=1), axis=0, return_index=True)
        unrepeated = np.zeros(n_faces, dtype=bool)
        unrepeated[first_of_each] = True
        keep = distinct & unrepeated
        kept = int(keep.sum())
        coarse.mesh_face[first_face : first_face + kept] = faces[keep]
        # Per-corner normals and texture coordinates follow their faces.
        for corner_table in (coarse.mesh_facenormal, coarse.mesh_facetexcoord):
            if corner_table.size:
                corner_table[first_face : first_face + kept] = corner_table[faces_block][keep]
        coarse.mesh_facenum[mesh] = kept
    return coarse


# Fields a task or a test may change on the physics model between frames that the renderer
# reads from its own model (poses come from MjData, so they need no copy).
_VISUAL_FIELDS = (
    "geom_rgba",
    "geom_group",
    "geom_size",
    "geom_matid",
    "site_rgba",
    "site_group",
    "site_size",
    "mat_rgba",
)


def sync_visual_fields(source: mujoco.MjModel, render_model: mujoco.MjModel) -> None:
    """Copy the colours, groups and sizes of `source` into the renderer's model."""
    for field in _VISUAL_FIELDS:
        np.copyto(getattr(render_model, field), getattr(source, field))
