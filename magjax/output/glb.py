"""The glTF binary container (GLB, also a VRM's): read within limits, written from what magjax holds.

A GLB is a 12-byte header (``glTF``, version 2, total length), then chunks of (length, type, data): the JSON chunk
first, at most one ``BIN`` chunk right after it, and chunks of other types that a reader ignores (glTF 2.0 §4.4.3).
``read_glb`` refuses a file over its size limit before reading it, checks that layout against the bytes read, caps the
JSON chunk, counts the chunks it ignores (no warning per chunk) and answers JSON nested too deeply with one line; ``write_glb`` writes a
JSON document and one binary chunk, and nothing else
(no file the document names is ever opened: pygltflib's ``save_binary`` would read any buffer's ``uri`` from disk).
"""

from __future__ import annotations

import dataclasses
import json
import os
import struct

import numpy as np

from magjax.core.errors import ModelFileError

MAGIC, JSON_CHUNK, BIN_CHUNK = b"glTF", 0x4E4F534A, 0x004E4942
#: the largest JSON chunk read (real characters' documents are well under 10 MB: their bulk is in the binary chunk)
MAX_JSON_BYTES = 64 * 2**20


@dataclasses.dataclass(frozen=True)
class Glb:
    """A GLB's parts: ``document`` the parsed JSON (a dict), ``blob`` the ``BIN`` chunk (``b""`` when absent),
    ``ignored`` how many chunks of other types it held."""

    document: dict
    blob: bytes
    ignored: int


def read_glb(path: str, max_bytes: int) -> Glb:
    """The GLB at ``path`` (``Glb``); a file over ``max_bytes``, not a GLB, truncated or with a damaged JSON chunk is one
    ``ModelFileError`` line naming the file."""
    size = os.path.getsize(path)
    if size > max_bytes:
        raise ModelFileError(f"{path}: {size / 2**20:.1f} MB, over the limit of {max_bytes / 2**20:g} MB for an avatar; "
                             "reduce its textures (or raise the limit: magjax serve --max-upload-mb)")
    with open(path, "rb") as fh:
        data = fh.read(size + 1)  # what the size said (a file that grew since is refused below)
    if len(data) > size:
        raise ModelFileError(f"{path}: the file changed while it was read; read it again once it is written")
    if len(data) < 12 or data[:4] != MAGIC:
        raise ModelFileError(f"{path}: not a glTF binary (no 'glTF' header); export the character as .glb or .vrm")
    version, length = struct.unpack_from("<II", data, 4)
    if version != 2:
        raise ModelFileError(f"{path}: a glTF binary of version {version}; only glTF 2.0 is read: re-export it")
    if length > len(data):
        raise ModelFileError(f"{path}: truncated ({len(data)} of the {length} bytes its header gives); copy the whole file again")
    at, document, blob, ignored, index = 12, None, b"", 0, 0
    while at < length:
        if at + 8 > length:
            raise ModelFileError(f"{path}: a chunk header past the file's end (byte {at}); the file is damaged: re-export it")
        chunk_length, chunk_type = struct.unpack_from("<II", data, at)
        start, at = at + 8, at + 8 + chunk_length
        if at > length:
            raise ModelFileError(f"{path}: chunk {index} runs past the file's end; the file is truncated or damaged: re-export it")
        if index == 0:
            if chunk_type != JSON_CHUNK:
                raise ModelFileError(f"{path}: the first chunk is not the JSON document; the file is damaged: re-export it")
            if chunk_length > MAX_JSON_BYTES:
                raise ModelFileError(f"{path}: a JSON document of {chunk_length / 2**20:.1f} MB, over the limit of "
                                     f"{MAX_JSON_BYTES / 2**20:g} MB; re-export it with its data in the binary chunk")
            document = parse_document(path, data[start:at])
        elif index == 1 and chunk_type == BIN_CHUNK:
            blob = data[start:at]
        elif chunk_type in (JSON_CHUNK, BIN_CHUNK):
            raise ModelFileError(f"{path}: a second {'JSON' if chunk_type == JSON_CHUNK else 'BIN'} chunk (chunk {index}); "
                                 "a glTF binary holds one of each: re-export it")
        else:
            ignored += 1
        index += 1
    if document is None:
        raise ModelFileError(f"{path}: a glTF binary without its JSON document; re-export it")
    return Glb(document, blob, ignored)


def parse_document(path: str, raw: bytes) -> dict:
    """A glTF JSON document (a dict); damaged, nested too deeply or holding NaN: one ``ModelFileError`` line."""
    try:
        document = json.loads(raw.decode("utf-8"), parse_constant=_no_constant)
    except (UnicodeDecodeError, ValueError) as exc:
        raise ModelFileError(f"{path}: the JSON document is damaged ({type(exc).__name__}: {str(exc)[:80]}); re-export it") from None
    except RecursionError:
        raise ModelFileError(f"{path}: the JSON document is nested too deeply to be a glTF; re-export it") from None
    if not isinstance(document, dict):
        raise ModelFileError(f"{path}: the JSON document is a {type(document).__name__}, not a glTF object; re-export it")
    return document


def _no_constant(name: str):
    raise ValueError(f"{name} is not a JSON number")


#: glTF component types -> numpy dtypes, and accessor types -> widths
COMPONENTS = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
WIDTHS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}


def accessor_array(document: dict, blob: bytes, index: int) -> np.ndarray:
    """Accessor ``index`` of a GLB's ``document`` as [count, width] (a tightly packed view of the binary chunk, as
    magjax writes them)."""
    acc = document["accessors"][index]
    view = document["bufferViews"][acc["bufferView"]]
    width, dtype = WIDTHS[acc["type"]], COMPONENTS[acc["componentType"]]
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    return np.frombuffer(blob, dtype, acc["count"] * width, start).reshape(acc["count"], width)


def glb_bytes(document_json: str, blob: bytes) -> bytes:
    """A GLB of ``document_json`` (a glTF document whose buffer 0 is the binary chunk) and ``blob``, each chunk padded
    to 4 bytes (JSON with spaces, the binary chunk with zeros)."""
    text = document_json.encode("utf-8")
    text += b" " * (-len(text) % 4)
    blob = bytes(blob) + b"\0" * (-len(blob) % 4)
    chunks = struct.pack("<II", len(text), JSON_CHUNK) + text
    if blob:
        chunks += struct.pack("<II", len(blob), BIN_CHUNK) + blob
    return MAGIC + struct.pack("<II", 2, 12 + len(chunks)) + chunks


def write_glb(path: str, document_json: str, blob: bytes) -> None:
    """Write ``glb_bytes(document_json, blob)`` at ``path``."""
    with open(path, "wb") as fh:
        fh.write(glb_bytes(document_json, blob))
