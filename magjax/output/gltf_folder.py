"""A ``.gltf`` and the files beside it (a Sketchfab download: ``scene.gltf``, ``scene.bin``, ``textures/``), read as
one self-contained document: every buffer and every image the document names is read from inside the ``.gltf``'s
own folder only, then packed into one binary chunk (buffer 0, as a GLB holds it), so that nothing downstream ever
sees a file name again.

A name is accepted only as a relative URI path (percent-decoded, as glTF's URIs are): no scheme or host
(``file:``, ``http:``), no absolute path, no ``..`` segment, no backslash, and, resolved with its symlinks, inside the
folder and a regular file. ``data:`` URIs are decoded in place. What is read is bounded by the avatar's size limit
in all. Anything else is one ``ModelFileError`` line naming the entry. A server upload is one file and is never a
``.gltf`` (nothing beside it to read).
"""

from __future__ import annotations

import base64
import binascii
import os
import urllib.parse

from magjax.core.errors import ModelFileError
from magjax.output.glb import MAX_JSON_BYTES, Glb, parse_document

_IMAGE_TYPES = {".png": "image/png", ".jpg": "image/jpeg", ".jpeg": "image/jpeg", ".webp": "image/webp", ".ktx2": "image/ktx2"}


class _Folder:
    def __init__(self, path: str, budget: int):
        self.path, self.budget = path, budget
        self.folder = os.path.realpath(os.path.dirname(os.path.abspath(path)))

    def fail(self, where: str, what: str, fix: str) -> None:
        raise ModelFileError(f"{self.path}: {where} {what}; {fix}")

    def read(self, uri, where: str) -> tuple[bytes, str]:
        """(bytes, the name's extension) of the file or ``data:`` URI ``uri``, checked (module docstring)."""
        if not isinstance(uri, str):
            self.fail(where, f"has a uri of {type(uri).__name__}", "the file is damaged: re-export it")
        if uri.startswith("data:"):
            header, sep, payload = uri.partition(",")
            if not sep or not header.endswith(";base64"):
                self.fail(where, "has a data: URI that is not base64", "re-export it")
            try:
                data = base64.b64decode(payload, validate=True)
            except (binascii.Error, ValueError):
                self.fail(where, "has a damaged base64 data: URI", "re-export it")
            return self.spend(data, where), ""
        shown = uri if len(uri) <= 60 else uri[:57] + "..."
        parts = urllib.parse.urlsplit(uri)
        rel = urllib.parse.unquote(parts.path)
        outside = (parts.scheme or parts.netloc or not rel or rel.startswith("/") or "\\" in rel or "\0" in rel
                   or ".." in rel.split("/") or os.path.isabs(rel))
        if outside:
            self.fail(where, f"names {shown!r}, outside the .gltf's folder: magjax reads only files beside it",
                      "put the file beside the .gltf and name it relatively, or export the character as .glb")
        full = os.path.realpath(os.path.join(self.folder, rel))
        if os.path.commonpath([self.folder, full]) != self.folder:
            self.fail(where, f"names {shown!r}, a link out of the .gltf's folder: magjax reads only files inside it",
                      "copy the file itself beside the .gltf, or export the character as .glb")
        if not os.path.isfile(full):
            self.fail(where, f"names {shown!r}, which is not a file beside the .gltf", "copy the character's whole folder")
        if os.path.getsize(full) > self.budget:
            self.fail(where, f"names {shown!r}, which takes the character over its size limit",
                      "reduce its textures (or raise the limit)")
        with open(full, "rb") as fh:
            return self.spend(fh.read(self.budget + 1), where), os.path.splitext(rel)[1].lower()

    def spend(self, data: bytes, where: str) -> bytes:
        if len(data) > self.budget:
            self.fail(where, "takes the character over its size limit", "reduce its textures (or raise the limit)")
        self.budget -= len(data)
        return data


def read_gltf(path: str, max_bytes: int) -> Glb:
    """The ``.gltf`` at ``path`` and the files it names, as a ``Glb`` whose document has one buffer, the blob (module
    docstring); at most ``max_bytes`` read in all."""
    size = os.path.getsize(path)
    if size > min(max_bytes, MAX_JSON_BYTES):
        raise ModelFileError(f"{path}: a .gltf of {size / 2**20:.1f} MB, over the limit of "
                             f"{min(max_bytes, MAX_JSON_BYTES) / 2**20:g} MB; export the character as .glb")
    with open(path, "rb") as fh:
        doc = parse_document(path, fh.read(size + 1))
    files = _Folder(path, max_bytes - size)
    buffers, views, images = doc.get("buffers", []), doc.get("bufferViews", []), doc.get("images", [])
    for name, items in (("buffers", buffers), ("bufferViews", views), ("images", images)):
        if not isinstance(items, list) or not all(isinstance(x, dict) for x in items):
            raise ModelFileError(f"{path}: '{name}' is not a list of objects; the file is damaged: re-export it")
    blob, offsets = bytearray(), []
    for i, buf in enumerate(buffers):
        length = buf.get("byteLength")
        if not isinstance(length, int) or isinstance(length, bool) or length < 0:
            raise ModelFileError(f"{path}: buffers[{i}] has no valid byteLength; the file is damaged: re-export it")
        if "uri" not in buf:
            raise ModelFileError(f"{path}: buffers[{i}] has no uri; in a .gltf every buffer names its data: re-export it")
        data, _ = files.read(buf["uri"], f"buffers[{i}]")
        if len(data) < length:
            raise ModelFileError(f"{path}: buffers[{i}] holds {len(data)} of its {length} bytes; copy the whole file again")
        blob += b"\0" * (-len(blob) % 8)
        offsets.append(len(blob))
        blob += data[:length]
    for i, view in enumerate(views):
        b = view.get("buffer")
        if not isinstance(b, int) or isinstance(b, bool) or not 0 <= b < len(buffers):
            raise ModelFileError(f"{path}: bufferViews[{i}].buffer is {b!r}, not one of the {len(buffers)} buffers; re-export it")
        offset = view.get("byteOffset", 0)
        if not isinstance(offset, int) or isinstance(offset, bool) or offset < 0:
            raise ModelFileError(f"{path}: bufferViews[{i}] has no valid byteOffset; the file is damaged: re-export it")
        view["buffer"], view["byteOffset"] = 0, offset + offsets[b]
    for i, image in enumerate(images):
        if "uri" in image and not (isinstance(image["uri"], str) and image["uri"].startswith("data:")):
            data, ext = files.read(image["uri"], f"images[{i}]")
            blob += b"\0" * (-len(blob) % 4)
            views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": len(data)})
            blob += data
            image.pop("uri")
            image["bufferView"] = len(views) - 1
            image.setdefault("mimeType", _IMAGE_TYPES.get(ext, "image/png"))
    if views:
        doc["bufferViews"] = views
    doc["buffers"] = [{"byteLength": len(blob)}] if buffers or blob else []
    return Glb(doc, bytes(blob), 0)
