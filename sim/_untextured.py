"""Untextured copies of pybullet_data mesh URDFs, so a body renders in the palette colour it is given.

The duck and jenga meshes name a texture in their ``.mtl`` (``map_Kd``). Under the EGL renderer
that texture survives ``changeVisualShape(rgbaColor=..., textureUniqueId=-1)`` and is multiplied
into the tint: a "blue duck" rendered olive, a "white jenga block" brown, which made the catalog's
colour names wrong for those categories. Loading a copy of the visual ``.obj`` with its material
lines removed leaves nothing to multiply, so the rgba is the colour, as it is for primitives.

The copies are written once into a cache folder under the system temp dir, named by the source
file's path, size and modification time (so an upgraded pybullet_data gets fresh copies), with atomic
renames so concurrent processes never read half a file; collision meshes keep pointing at the
originals in pybullet_data.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import pybullet_data

_MATERIAL_PREFIXES = ("mtllib", "usemtl")


def _cache_dir() -> Path:
    folder = Path(tempfile.gettempdir()) / "pick-console-untextured"
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def _stamp(path: Path) -> str:
    st = path.stat()
    return hashlib.sha1(f"{path.resolve()}|{st.st_size}|{st.st_mtime_ns}".encode()).hexdigest()[:10]


def _write_atomic(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".part")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)


def strip_materials(obj_text: str) -> str:
    """An .obj's text without its ``mtllib`` / ``usemtl`` lines (geometry and UVs unchanged)."""
    lines = obj_text.splitlines(keepends=True)
    return "".join(line for line in lines if not line.lstrip().startswith(_MATERIAL_PREFIXES))


def untextured_urdf(urdf_relative: str) -> Path:
    """Path of a copy of ``pybullet_data/<urdf_relative>`` whose visual meshes carry no material.

    Mesh paths in the copy are absolute; visual ``.obj`` meshes point at stripped copies, other
    meshes (collision, non-obj visuals) at the originals.
    """
    data = Path(pybullet_data.getDataPath())
    source = data / urdf_relative
    if not source.is_file():
        raise FileNotFoundError(f"mesh URDF {urdf_relative!r} is not in pybullet_data ({data})")
    cache = _cache_dir()
    name = f"{urdf_relative.replace('/', '__')}-{_stamp(source)}"
    target = cache / f"{name}.urdf"
    if target.is_file():
        return target
    tree = ET.parse(source)
    for element in tree.getroot().iter():
        if element.tag not in ("visual", "collision"):
            continue
        for mesh in element.iter("mesh"):
            mesh_path = (source.parent / mesh.attrib["filename"]).resolve()
            if element.tag == "visual" and mesh_path.suffix.lower() == ".obj":
                stripped = cache / f"{name}__{mesh_path.stem}-{_stamp(mesh_path)}.obj"
                if not stripped.is_file():
                    _write_atomic(stripped, strip_materials(mesh_path.read_text(errors="replace")))
                mesh.attrib["filename"] = str(stripped)
            else:
                mesh.attrib["filename"] = str(mesh_path)
    _write_atomic(target, ET.tostring(tree.getroot(), encoding="unicode"))
    return target
