"""Copies of pybullet_data mesh URDFs that render as they should: without materials, or with row-aligned textures.

The duck and jenga meshes name a texture in their ``.mtl`` (``map_Kd``). Under the EGL renderer
that texture survives ``changeVisualShape(rgbaColor=..., textureUniqueId=-1)`` and is multiplied
into the tint: a "blue duck" rendered olive, a "white jenga block" brown, which made the catalog's
colour names wrong for those categories. Loading a copy of the visual ``.obj`` with its material
lines removed leaves nothing to multiply, so the rgba is the colour, as it is for primitives.

The copies are written once into a cache folder under the system temp dir, named by the source
file's path, size and modification time (so an upgraded pybullet_data gets fresh copies), with atomic
renames so concurrent processes never read half a file; collision meshes keep pointing at the
originals in pybullet_data.

The tray is the other case. The EGL plugin hands a texture to Mesa with OpenGL's default unpack
alignment of 4 bytes, so Mesa reads every row as a whole number of 4-byte words. A texture whose RGB
rows are not (the tray's ``tray.jpg`` is an odd number of pixels wide) is read past the end of the
plugin's buffer: the last row overruns it, which faults the process when the buffer ends near a page
boundary (in ``GLInstancingRenderer::updateTexture``), and every row is sheared in the picture.
:func:`row_aligned_urdf` loads a copy whose texture is resampled to a width whose rows fill whole words,
so no read leaves the buffer and the tray shows its texture as it is.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Callable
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


def _write_atomic(path: Path, content: str | bytes) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".part")
    with os.fdopen(fd, "wb") as f:
        f.write(content.encode() if isinstance(content, str) else content)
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
    return _copied_urdf(urdf_relative, "", lambda name, mesh_path: strip_materials(mesh_path.read_text(errors="replace")))


TEXTURE_ROW_ALIGNMENT_BYTES = 4
"""OpenGL's default ``GL_UNPACK_ALIGNMENT``, which pybullet's EGL plugin does not change."""


def row_aligned_width(width: int, channels: int) -> int:
    """The nearest width not above ``width`` whose rows of ``channels`` bytes per pixel fill whole
    4-byte words."""
    aligned = width
    while aligned > 1 and (aligned * channels) % TEXTURE_ROW_ALIGNMENT_BYTES:
        aligned -= 1
    return aligned


def row_aligned_urdf(urdf_relative: str) -> Path:
    """Path of a copy of ``pybullet_data/<urdf_relative>`` whose visual meshes' textures have rows of a
    whole number of 4-byte words (see the module docstring: the EGL plugin reads past the end of any
    other).

    A visual ``.obj`` is copied with its material library and textures, side by side in the cache (the
    loader finds them by name beside the .obj); a texture (``map_*``) whose rows would not be aligned
    is resampled to :func:`row_aligned_width` (texture coordinates are relative, so the mapping is
    unchanged).
    """
    return _copied_urdf(urdf_relative, "aligned", _row_aligned_obj)


def _row_aligned_obj(name: str, mesh_path: Path) -> str:
    cache = _cache_dir()
    lines = []
    for line in mesh_path.read_text(errors="replace").splitlines(keepends=True):
        parts = line.split(maxsplit=1)
        if len(parts) == 2 and parts[0] == "mtllib":
            library = (mesh_path.parent / parts[1].strip()).resolve()
            copy_name = f"{name}__{library.stem}-{_stamp(library)}.mtl"
            if not (cache / copy_name).is_file():
                _write_atomic(cache / copy_name, _row_aligned_mtl(name, library))
            line = f"mtllib {copy_name}\n"  # the loader looks for it beside the copied .obj
        lines.append(line)
    return "".join(lines)


def _row_aligned_mtl(name: str, library: Path) -> str:
    import cv2

    cache = _cache_dir()
    lines = []
    for line in library.read_text(errors="replace").splitlines(keepends=True):
        parts = line.split(maxsplit=1)
        if len(parts) == 2 and parts[0].startswith("map_"):
            texture = (library.parent / parts[1].strip()).resolve()
            image = cv2.imread(str(texture), cv2.IMREAD_UNCHANGED) if texture.is_file() else None
            if image is None:
                raise FileNotFoundError(f"{library} names a texture that cannot be read: {texture}")
            height, width = image.shape[:2]
            aligned = row_aligned_width(width, 1 if image.ndim == 2 else int(image.shape[2]))
            # Every texture is copied beside the copied .mtl: the loader looks for it there, by name.
            copy_name = f"{name}__{texture.stem}-{_stamp(texture)}-w{aligned}.png"
            if not (cache / copy_name).is_file():
                resized = image if aligned == width else cv2.resize(image, (aligned, height), interpolation=cv2.INTER_AREA)
                ok, encoded = cv2.imencode(".png", resized)
                if not ok:
                    raise OSError(f"could not encode a copy of {texture}")
                _write_atomic(cache / copy_name, encoded.tobytes())
            line = f"{parts[0]} {copy_name}\n"
        lines.append(line)
    return "".join(lines)


def _copied_urdf(urdf_relative: str, variant: str, visual_obj: Callable[[str, Path], str]) -> Path:
    """A copy of ``pybullet_data/<urdf_relative>`` in the cache with absolute mesh paths, each visual
    ``.obj`` replaced by a copy whose text is ``visual_obj(copy_name_prefix, original_path)``."""
    data = Path(pybullet_data.getDataPath())
    source = data / urdf_relative
    if not source.is_file():
        raise FileNotFoundError(f"mesh URDF {urdf_relative!r} is not in pybullet_data ({data})")
    cache = _cache_dir()
    name = f"{urdf_relative.replace('/', '__')}{'-' + variant if variant else ''}-{_stamp(source)}"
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
                copied = cache / f"{name}__{mesh_path.stem}-{_stamp(mesh_path)}.obj"
                if not copied.is_file():
                    _write_atomic(copied, visual_obj(name, mesh_path))
                mesh.attrib["filename"] = str(copied)
            else:
                mesh.attrib["filename"] = str(mesh_path)
    _write_atomic(target, ET.tostring(tree.getroot(), encoding="unicode"))
    return target
