"""Binary glTF 2.0 (.glb) written and read by hand (JSON chunk + BIN chunk, no dependency), and the
morph-target animation of one sample (`populate --glb-format morph`; the default motion.glb is skinned:
`scenemotion.render.skinned`, the room once per scene: `scenemotion.render.room_glb`). Reading back:
`read_glb`, `decode_body_animation` (morph or skinned) and `skinned_vertices`, which re-poses an armature
from the file alone (node TRS → joint matrices → inverse bind matrices → LBS), as a viewer does.

Last step of the pipeline (outputs). In the morph file the body is one mesh whose base is the first exported
frame and which carries one morph target per later exported frame (the displacement from the base);
one animation drives the morph `weights` (one-hot per keyframe, keyframe time = frame index / fps),
so each keyframe shows its frame exactly and LINEAR interpolation blends neighbouring frames. glTF
is y-up: the root node rotates our z-up world by −90° about x, so Blender (which turns y-up back
into z-up) shows the room upright in the original coordinates.

Morph targets, not sparse accessors or one node per frame: every vertex moves in every frame, so a
sparse target would store as much as a dense one, and per-frame meshes shown by animating node scale
would reach Blender as T separate objects; morph-target weights become one mesh's shape-key animation.

Size (float32): positions (K − 1) × V × 12 bytes, the same again for normal targets when `normals`
is on, plus K × (K − 1) × 4 bytes of weights, for K exported frames. Measured for T = 300 frames:
Anny low-res (V = 1229) 9.3 MB with normals, 4.9 MB without; Anny full (V = 13718) 99 MB and 50 MB;
`stride=2` halves each. Use `stride` or `max_frames` for long motions (the weights grow as K²).
"""

from __future__ import annotations

import json
import math
import struct
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from scenemotion.errors import BodyInputError, ConfigError, InputFileError
from scenemotion.io.atomic import atomic_path

GLB_MAGIC = b"glTF"
CHUNK_JSON = 0x4E4F534A
CHUNK_BIN = 0x004E4942
#: root node rotation (x, y, z, w): −90° about x maps z-up (x, y, z) to y-up (x, z, −y)
Z_UP_TO_Y_UP = (-math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5))
#: the same rotation as a matrix acting on column vectors
Z_UP_TO_Y_UP_MATRIX = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])

_ARRAY_BUFFER = 34962
_ELEMENT_ARRAY_BUFFER = 34963
_FLOAT, _UBYTE, _USHORT, _UINT = 5126, 5121, 5123, 5125
_COMPONENT_DTYPES = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_TYPE_SIZES = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}

DEFAULT_BODY_COLOR = (0.85, 0.45, 0.25, 1.0)
#: `asset.generator` of every file: the writer's first module name, kept so that files stay byte-identical
GENERATOR = "scenemotion.io.glb"
DEFAULT_SCENE_COLOR = (0.78, 0.78, 0.76, 1.0)


def _pad4(n: int) -> int:
    return (4 - n % 4) % 4


class _Builder:
    """Accumulates the BIN chunk and the bufferViews/accessors that describe it."""

    def __init__(self) -> None:
        self.parts: list[bytes] = []
        self.length = 0
        self.views: list[dict[str, Any]] = []
        self.accessors: list[dict[str, Any]] = []

    def view(self, data: np.ndarray, target: int | None = None, stride: int | None = None) -> int:
        """Append `data` (C order) as a new 4-byte aligned bufferView; returns its index."""
        raw = np.ascontiguousarray(data).tobytes()
        view: dict[str, Any] = {"buffer": 0, "byteOffset": self.length, "byteLength": len(raw)}
        if target is not None:
            view["target"] = target
        if stride is not None:
            view["byteStride"] = stride
        self.parts.append(raw)
        self.parts.append(b"\x00" * _pad4(len(raw)))
        self.length += len(raw) + _pad4(len(raw))
        self.views.append(view)
        return len(self.views) - 1

    def accessor(self, view: int, component: int, count: int, kind: str, *, offset: int = 0,
                 values: np.ndarray | None = None, normalized: bool = False) -> int:
        """Describe `count` items of `kind` in `view` at byte `offset`; min/max from `values` when given."""
        acc: dict[str, Any] = {"bufferView": view, "componentType": component, "count": int(count), "type": kind}
        if offset:
            acc["byteOffset"] = int(offset)
        if normalized:
            acc["normalized"] = True
        if values is not None:
            flat = values.reshape(count, _TYPE_SIZES[kind])
            cast = float if component == _FLOAT else int
            acc["min"] = [cast(v) for v in flat.min(axis=0)]
            acc["max"] = [cast(v) for v in flat.max(axis=0)]
        self.accessors.append(acc)
        return len(self.accessors) - 1

    def array(self, data: np.ndarray, kind: str, target: int | None = None, min_max: bool = False,
              normalized: bool = False) -> int:
        """One array in its own bufferView with one accessor over it."""
        component = {np.dtype(np.float32): _FLOAT, np.dtype(np.uint8): _UBYTE, np.dtype(np.uint16): _USHORT,
                     np.dtype(np.uint32): _UINT}[data.dtype]
        count = data.size // _TYPE_SIZES[kind]
        v = self.view(data, target)
        return self.accessor(v, component, count, kind, values=data if min_max else None, normalized=normalized)

    def bin(self) -> bytes:
        return b"".join(self.parts)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals `(..., V, 3)` float32 of meshes `(..., V, 3)` sharing `faces (F, 3)`."""
    from scipy.sparse import csr_matrix

    v = np.asarray(vertices)
    lead, n_v, n_f = v.shape[:-2], v.shape[-2], faces.shape[0]
    flat = v.reshape(-1, n_v, 3)
    incidence = csr_matrix((np.ones(3 * n_f), (faces.reshape(-1), np.repeat(np.arange(n_f), 3))), shape=(n_v, n_f))
    out = np.empty(flat.shape, dtype=np.float32)
    chunk = max(1, 1_000_000 // max(n_f, 1))  # frames per step: bounds the temporaries to ~100 MB
    for s in range(0, len(flat), chunk):
        part = flat[s:s + chunk].astype(np.float64)
        a, b_, c = (part[:, faces[:, k]] for k in range(3))  # (B, F, 3) corners
        e1, e2 = b_ - a, c - a
        face_n = np.empty_like(e1)  # 2 × area × unit normal (np.cross is slower on these shapes)
        face_n[..., 0] = e1[..., 1] * e2[..., 2] - e1[..., 2] * e2[..., 1]
        face_n[..., 1] = e1[..., 2] * e2[..., 0] - e1[..., 0] * e2[..., 2]
        face_n[..., 2] = e1[..., 0] * e2[..., 1] - e1[..., 1] * e2[..., 0]
        summed = np.asarray(incidence @ face_n.transpose(1, 0, 2).reshape(n_f, -1))  # (V, B * 3)
        summed = summed.reshape(n_v, -1, 3).transpose(1, 0, 2)
        norm = np.linalg.norm(summed, axis=-1, keepdims=True)
        out[s:s + chunk] = np.where(norm > 1e-30, summed / np.maximum(norm, 1e-30), np.array([0.0, 0.0, 1.0]))
    return out.reshape(*lead, n_v, 3)


def export_frame_indices(n_frames: int, stride: int = 1, max_frames: int | None = None) -> np.ndarray:
    """Frames `(K,)` kept for export: every `stride`-th frame plus the last one, then at most `max_frames`
    of those, evenly spread (first and last always kept)."""
    if stride < 1:
        raise ConfigError(f"stride={stride}: must be >= 1 (1 keeps every frame)")
    if max_frames is not None and max_frames < 1:
        raise ConfigError(f"max_frames={max_frames}: must be >= 1, or None for no limit")
    idx = np.arange(0, n_frames, stride)
    if idx[-1] != n_frames - 1:
        idx = np.append(idx, n_frames - 1)
    if max_frames is not None and len(idx) > max_frames:
        pick = np.unique(np.round(np.linspace(0, len(idx) - 1, max_frames)).astype(np.int64))
        idx = idx[pick]
    return idx


def _rgba(color: Sequence[float], name: str) -> list[float]:
    c = [float(x) for x in color]
    if len(c) == 3:
        c.append(1.0)
    if len(c) != 4 or not all(0.0 <= x <= 1.0 for x in c):
        raise ConfigError(f"{name}={tuple(color)}: give RGB or RGBA with components in [0, 1]")
    return c


def _check_body(vertices: np.ndarray, faces: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray]:
    vertices = np.asarray(vertices)
    faces = np.asarray(faces)
    if vertices.ndim != 3 or vertices.shape[-1] != 3 or vertices.shape[0] < 1 or vertices.shape[1] < 3:
        raise BodyInputError(f"vertices must be (T, V, 3) world metres with T >= 1, got {vertices.shape}; "
                             "pose the body with BodyModel.forward and pass .vertices")
    if not np.isfinite(vertices).all():
        raise BodyInputError("vertices contain NaN or infinity; check the motion before exporting it")
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0 or not np.issubdtype(faces.dtype, np.integer):
        raise BodyInputError(f"body_faces must be (F, 3) integers, got {faces.shape} {faces.dtype}; "
                             "pass BodyModel.faces")
    if faces.min() < 0 or faces.max() >= vertices.shape[1]:
        raise BodyInputError(f"body_faces index vertices 0..{vertices.shape[1] - 1}, got {faces.min()}..{faces.max()}; "
                             "faces and vertices must come from the same body topology")
    if not (np.isfinite(fps) and fps > 0):
        raise ConfigError(f"fps={fps}: must be a positive number of frames per second")
    return vertices, faces


def _material(name: str, rgba: list[float], double_sided: bool) -> dict[str, Any]:
    return {"name": name, "doubleSided": double_sided,
            "pbrMetallicRoughness": {"baseColorFactor": rgba, "metallicFactor": 0.0, "roughnessFactor": 0.8}}


def _indices(b: _Builder, faces: np.ndarray, n_vertices: int) -> int:
    dtype = np.uint16 if n_vertices < 65535 else np.uint32
    return b.array(faces.astype(dtype).reshape(-1), "SCALAR", _ELEMENT_ARRAY_BUFFER)


def _room_mesh(b: _Builder, mesh: Any, rgba: list[float], material: int = 0) -> tuple[dict[str, Any], dict[str, Any]]:
    import trimesh

    if not isinstance(mesh, trimesh.Trimesh):
        raise ConfigError(f"scene_mesh must be a trimesh.Trimesh (or None), got {type(mesh).__name__}; "
                          "use Scene.to_trimesh() or trimesh.load(path, force='mesh')")
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces, dtype=np.int64)
    if len(f) == 0 or not np.isfinite(v).all():
        raise ConfigError("scene_mesh has no triangles or non-finite vertices; pass the loaded room mesh")
    attrs = {"POSITION": b.array(v.astype(np.float32), "VEC3", _ARRAY_BUFFER, min_max=True)}
    if getattr(mesh.visual, "kind", None) == "vertex":
        colors = np.asarray(mesh.visual.vertex_colors, dtype=np.uint8)
        if colors.shape == (len(v), 4):
            attrs["COLOR_0"] = b.array(np.ascontiguousarray(colors), "VEC4", _ARRAY_BUFFER, normalized=True)
            rgba = [1.0, 1.0, 1.0, 1.0]  # the colours are the room's own; don't tint them
    prim = {"attributes": attrs, "indices": _indices(b, f, len(v)), "material": material, "mode": 4}
    return {"name": "room", "primitives": [prim]}, _material("room", rgba, double_sided=True)


def write_animated_glb(path: str | Path, scene_mesh: Any | None, body_faces: np.ndarray, vertices: np.ndarray,
                       fps: float, *, body_color: Sequence[float] = DEFAULT_BODY_COLOR,
                       scene_color: Sequence[float] = DEFAULT_SCENE_COLOR, max_frames: int | None = None,
                       stride: int = 1, normals: bool = True, interpolation: str = "LINEAR") -> Path:
    """Write the room (static, `scene_mesh` a `trimesh.Trimesh` in the z-up world, or None) and the body
    `vertices (T, V, 3)` (world z-up metres, `body_faces (F, 3)`) animated at `fps` as one .glb, atomically.

    Frames kept: `export_frame_indices(T, stride, max_frames)`; keyframe k sits at its original frame
    index / fps, so the duration is kept whatever the stride. `normals` adds vertex normals to the base
    and normal morph targets (doubles the body's size; without them viewers compute flat normals).
    `interpolation` is "LINEAR" (blend of neighbouring frames) or "STEP". Returns `path`.
    """
    vertices, body_faces = _check_body(vertices, body_faces, fps)
    if interpolation not in ("LINEAR", "STEP"):
        raise ConfigError(f"interpolation={interpolation!r}: use 'LINEAR' or 'STEP'")
    body_rgba, scene_rgba = _rgba(body_color, "body_color"), _rgba(scene_color, "scene_color")
    idx = export_frame_indices(len(vertices), stride, max_frames)
    frames = np.asarray(vertices[idx], dtype=np.float64)  # (K, V, 3)
    n_keys, n_v = frames.shape[:2]

    b = _Builder()
    meshes: list[dict[str, Any]] = []
    materials: list[dict[str, Any]] = []
    nodes: list[dict[str, Any]] = [{"name": "world_z_up", "rotation": list(Z_UP_TO_Y_UP), "children": []}]
    if scene_mesh is not None:
        room, mat = _room_mesh(b, scene_mesh, scene_rgba)
        meshes.append(room)
        materials.append(mat)
        nodes.append({"name": "room", "mesh": 0})
        nodes[0]["children"].append(len(nodes) - 1)

    base = frames[0].astype(np.float32)
    attrs = {"POSITION": b.array(base, "VEC3", _ARRAY_BUFFER, min_max=True)}
    all_normals = vertex_normals(frames, body_faces) if normals else None
    if all_normals is not None:
        attrs["NORMAL"] = b.array(all_normals[0], "VEC3", _ARRAY_BUFFER)
    body_prim: dict[str, Any] = {"attributes": attrs, "indices": _indices(b, body_faces, n_v),
                                 "material": len(materials), "mode": 4}
    body_mesh: dict[str, Any] = {"name": "body", "primitives": [body_prim]}
    materials.append(_material("body", body_rgba, double_sided=False))
    n_targets = n_keys - 1
    if n_targets > 0:
        disp = (frames[1:] - frames[0]).astype(np.float32)  # (K-1, V, 3)
        pos_view = b.view(disp, _ARRAY_BUFFER, stride=12)
        targets: list[dict[str, int]] = [
            {"POSITION": b.accessor(pos_view, _FLOAT, n_v, "VEC3", offset=j * n_v * 12, values=disp[j])}
            for j in range(n_targets)]
        if all_normals is not None:
            ndisp = all_normals[1:] - all_normals[0]
            nrm_view = b.view(ndisp, _ARRAY_BUFFER, stride=12)
            for j in range(n_targets):
                targets[j]["NORMAL"] = b.accessor(nrm_view, _FLOAT, n_v, "VEC3", offset=j * n_v * 12)
        body_prim["targets"] = targets
        body_mesh["weights"] = [0.0] * n_targets
        body_mesh["extras"] = {"targetNames": [f"frame_{int(i):05d}" for i in idx[1:]]}
    meshes.append(body_mesh)
    nodes.append({"name": "body", "mesh": len(meshes) - 1})
    nodes[0]["children"].append(len(nodes) - 1)
    body_node = len(nodes) - 1

    doc: dict[str, Any] = {
        "asset": {"version": "2.0", "generator": GENERATOR,
                  "extras": {"fps": float(fps), "frame_indices": [int(i) for i in idx],
                             "up": "source world is z-up; node 'world_z_up' rotates it to glTF y-up"}},
        "scene": 0,
        "scenes": [{"name": "scenemotion", "nodes": [0]}],
        "nodes": nodes, "meshes": meshes, "materials": materials,
    }
    if n_targets > 0:
        times = (idx / float(fps)).astype(np.float32)
        weights = np.zeros((n_keys, n_targets), dtype=np.float32)
        weights[np.arange(1, n_keys), np.arange(n_targets)] = 1.0  # keyframe k shows frame k exactly
        t_acc = b.array(times, "SCALAR", min_max=True)
        w_acc = b.array(weights.reshape(-1), "SCALAR")
        doc["animations"] = [{"name": "motion",
                              "samplers": [{"input": t_acc, "output": w_acc, "interpolation": interpolation}],
                              "channels": [{"sampler": 0, "target": {"node": body_node, "path": "weights"}}]}]
    return write_glb(path, doc, b)


def write_glb(path: str | Path, doc: dict[str, Any], b: _Builder) -> Path:
    """Write the glTF JSON `doc` with `b`'s accessors, bufferViews and BIN chunk as one .glb, atomically.

    Compact JSON in insertion order, no NaN: equal inputs give equal bytes."""
    doc = dict(doc)
    doc["accessors"], doc["bufferViews"] = b.accessors, b.views
    bin_chunk = b.bin()
    if bin_chunk:
        doc["buffers"] = [{"byteLength": len(bin_chunk)}]
    json_bytes = json.dumps(doc, separators=(",", ":"), allow_nan=False).encode()
    json_bytes += b" " * _pad4(len(json_bytes))
    total = 12 + 8 + len(json_bytes) + (8 + len(bin_chunk) if bin_chunk else 0)
    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(GLB_MAGIC + struct.pack("<II", 2, total))
        fh.write(struct.pack("<II", len(json_bytes), CHUNK_JSON))
        fh.write(json_bytes)
        if bin_chunk:
            fh.write(struct.pack("<II", len(bin_chunk), CHUNK_BIN))
            fh.write(bin_chunk)
    return path


def read_glb_json(path: str | Path) -> dict[str, Any] | None:
    """The JSON chunk of a .glb without reading its BIN chunk (cheap up-to-date checks); None when `path`
    is missing or not a readable .glb."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(20)
            if len(head) < 20 or head[:4] != GLB_MAGIC:
                return None
            n, kind = struct.unpack_from("<II", head, 12)
            if kind != CHUNK_JSON:
                return None
            return json.loads(fh.read(n))
    except (OSError, ValueError):
        return None


def _bad(path: Path, problem: str) -> InputFileError:
    return InputFileError(path, problem, "is it a binary glTF 2.0 file? re-export it with write_animated_glb")


def _decode_accessor(doc: dict[str, Any], views: list[bytes], acc: dict[str, Any]) -> np.ndarray:
    dtype = np.dtype(_COMPONENT_DTYPES[acc["componentType"]]).newbyteorder("<")
    width = _TYPE_SIZES[acc["type"]]
    count = int(acc["count"])
    if "bufferView" in acc:
        view = doc["bufferViews"][acc["bufferView"]]
        data = views[acc["bufferView"]]
        start = int(acc.get("byteOffset", 0))
        row = width * dtype.itemsize
        stride = int(view.get("byteStride", row))
        raw = np.frombuffer(data, dtype=np.uint8, count=(count - 1) * stride + row, offset=start) if count else \
            np.zeros(0, np.uint8)
        rows = np.lib.stride_tricks.as_strided(raw, (count, row), (stride, 1)) if count else raw.reshape(0, row)
        out = np.ascontiguousarray(rows).view(dtype).reshape(count, width).copy()
    else:
        out = np.zeros((count, width), dtype=dtype)
    sparse = acc.get("sparse")
    if sparse:
        n = int(sparse["count"])
        ind_acc = {"bufferView": sparse["indices"]["bufferView"], "byteOffset": sparse["indices"].get("byteOffset", 0),
                   "componentType": sparse["indices"]["componentType"], "count": n, "type": "SCALAR"}
        val_acc = {"bufferView": sparse["values"]["bufferView"], "byteOffset": sparse["values"].get("byteOffset", 0),
                   "componentType": acc["componentType"], "count": n, "type": acc["type"]}
        out[_decode_accessor(doc, views, ind_acc)[:, 0].astype(np.int64)] = _decode_accessor(doc, views, val_acc)
    return out[:, 0] if width == 1 else out


def read_glb(path: str | Path) -> dict[str, Any]:
    """Parse a .glb: `{"version", "length", "chunks": [(type, byte offset, byte length)], "json": dict,
    "bin": bytes, "accessors": [ndarray (count,) or (count, n)]}` (accessors decoded, not normalised)."""
    path = Path(path)
    data = path.read_bytes()
    if len(data) < 20 or data[:4] != GLB_MAGIC:
        raise _bad(path, "no glTF magic in the first 4 bytes")
    version, length = struct.unpack_from("<II", data, 4)
    if version != 2:
        raise _bad(path, f"glTF container version {version}, expected 2")
    if length != len(data):
        raise _bad(path, f"header says {length} bytes, the file has {len(data)}")
    chunks: list[tuple[int, int, int]] = []
    pos = 12
    while pos < length:
        if pos + 8 > length:
            raise _bad(path, f"truncated chunk header at byte {pos}")
        n, kind = struct.unpack_from("<II", data, pos)
        if pos + 8 + n > length:
            raise _bad(path, f"chunk at byte {pos} runs past the end of the file")
        chunks.append((kind, pos + 8, n))
        pos += 8 + n
    if not chunks or chunks[0][0] != CHUNK_JSON:
        raise _bad(path, "the first chunk is not JSON")
    doc = json.loads(data[chunks[0][1]:chunks[0][1] + chunks[0][2]])
    binary = b""
    if len(chunks) > 1 and chunks[1][0] == CHUNK_BIN:
        binary = data[chunks[1][1]:chunks[1][1] + chunks[1][2]]
    views = []
    for view in doc.get("bufferViews", []):
        start = int(view.get("byteOffset", 0))
        if view["buffer"] != 0 or start + view["byteLength"] > len(binary):
            raise _bad(path, "a bufferView lies outside the BIN chunk")
        views.append(binary[start:start + view["byteLength"]])
    accessors = [_decode_accessor(doc, views, a) for a in doc.get("accessors", [])]
    return {"version": version, "length": length, "chunks": chunks, "json": doc, "bin": binary,
            "accessors": accessors}


def decode_body_animation(glb: dict[str, Any], node_name: str = "body") -> tuple[np.ndarray, np.ndarray]:
    """Keyframe times `(K,)` seconds and body vertices `(K, V, 3)` from `read_glb`'s result: base + Σ weights ×
    targets at each keyframe (a skinned body: its armature re-posed, `skinned.skinned_vertices`). Mesh data is stored in the z-up world (the root node's rotation turns it y-up
    at render time), so these are z-up world metres; rotate by `Z_UP_TO_Y_UP_MATRIX` for glTF world space."""
    doc, acc = glb["json"], glb["accessors"]
    nodes = doc["nodes"]
    node = next((i for i, n in enumerate(nodes) if n.get("name") == node_name), None)
    if node is None:
        raise ConfigError(f"no node named {node_name!r} in the glb; nodes: {[n.get('name') for n in nodes]}")
    if "skin" in nodes[node]:  # a skinned motion.glb (render.skinned): re-pose its armature
        return skinned_vertices(glb, node_name)
    prim = doc["meshes"][nodes[node]["mesh"]]["primitives"][0]
    base = acc[prim["attributes"]["POSITION"]].astype(np.float64)
    targets = [acc[t["POSITION"]].astype(np.float64) for t in prim.get("targets", [])]
    channel = next((c, a) for a in doc.get("animations", []) for c in a["channels"]
                   if c["target"].get("node") == node and c["target"]["path"] == "weights") \
        if targets else None
    if channel is None:
        times, frames = np.zeros(1), base[None]
    else:
        c, anim = channel
        sampler = anim["samplers"][c["sampler"]]
        times = acc[sampler["input"]].astype(np.float64)
        w = acc[sampler["output"]].astype(np.float64).reshape(len(times), len(targets))
        frames = base[None] + np.einsum("kt,tvc->kvc", w, np.stack(targets))
    return times, frames


# ---- reading back: re-pose the armature from the file alone (glTF 2.0 spec, "Skins") ----------------

def _node_matrices(node: Mapping[str, Any], n_frames: int, animated: Mapping[str, np.ndarray]) -> np.ndarray:
    """`(K, 4, 4)` local matrices T · R · S of one node, its animated paths replacing its static TRS."""
    out = np.tile(np.eye(4), (n_frames, 1, 1))
    if "matrix" in node:
        return out @ np.asarray(node["matrix"], np.float64).reshape(4, 4).T
    t = animated.get("translation", np.asarray(node.get("translation", [0.0, 0.0, 0.0]), np.float64)[None])
    r = animated.get("rotation", np.asarray(node.get("rotation", [0.0, 0.0, 0.0, 1.0]), np.float64)[None])
    s = animated.get("scale", np.asarray(node.get("scale", [1.0, 1.0, 1.0]), np.float64)[None])
    out[:, :3, :3] = Rotation.from_quat(np.broadcast_to(r, (n_frames, 4))).as_matrix() * \
        np.broadcast_to(s, (n_frames, 3))[:, None, :]
    out[:, :3, 3] = np.broadcast_to(t, (n_frames, 3))
    return out


def world_matrices(doc: Mapping[str, Any], accessors: Sequence[np.ndarray],
                   animation: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Keyframe times `(K,)` and the global matrix `(K, N, 4, 4)` of every node at each keyframe of
    `animation` (every channel must share one input: the case of our files)."""
    nodes = doc["nodes"]
    anim = (doc.get("animations") or [None])[animation] if doc.get("animations") else None
    per_node: dict[int, dict[str, np.ndarray]] = {}
    times = np.zeros(1)
    if anim is not None:
        inputs = {anim["samplers"][c["sampler"]]["input"] for c in anim["channels"]}
        first = accessors[min(inputs)].astype(np.float64)
        for i in inputs:
            if not np.array_equal(accessors[i].astype(np.float64), first):
                raise ConfigError("the animation's channels have different keyframe times; resample them to one")
        times = first
        for c in anim["channels"]:
            sampler = anim["samplers"][c["sampler"]]
            if sampler.get("interpolation", "LINEAR") == "CUBICSPLINE":
                raise ConfigError("CUBICSPLINE channels are not supported by this reader")
            values = accessors[sampler["output"]].astype(np.float64).reshape(len(times), -1)
            per_node.setdefault(c["target"]["node"], {})[c["target"]["path"]] = values
    n_frames = len(times)
    parent = {c: p for p, n in enumerate(nodes) for c in n.get("children", [])}
    world = np.zeros((n_frames, len(nodes), 4, 4))
    done: set[int] = set()

    def visit(i: int) -> None:
        if i in done:
            return
        local = _node_matrices(nodes[i], n_frames, per_node.get(i, {}))
        if i in parent:
            visit(parent[i])
            world[:, i] = world[:, parent[i]] @ local
        else:
            world[:, i] = local
        done.add(i)

    for i in range(len(nodes)):
        visit(i)
    return times, world


def skinned_vertices(glb: Mapping[str, Any], node_name: str = "body") -> tuple[np.ndarray, np.ndarray]:
    """Keyframe times `(K,)` and the skinned mesh of node `node_name` at each, `(K, V, 3)` in our z-up world
    metres, from `glb.read_glb`'s result alone: node TRS per keyframe → joint world matrices → inverse
    bind matrices → LBS with the file's JOINTS_n / WEIGHTS_n (glTF 2.0 "Skins")."""
    doc, acc = glb["json"], glb["accessors"]
    nodes = doc["nodes"]
    idx = next((i for i, n in enumerate(nodes) if n.get("name") == node_name and "skin" in n), None)
    if idx is None:
        raise ConfigError(f"no skinned node named {node_name!r} in the glb")
    skin = doc["skins"][nodes[idx]["skin"]]
    prim = doc["meshes"][nodes[idx]["mesh"]]["primitives"][0]
    times, world = world_matrices(doc, acc)
    ibm = acc[skin["inverseBindMatrices"]].astype(np.float64).reshape(-1, 4, 4).transpose(0, 2, 1)
    joint_mats = np.linalg.inv(world[:, idx])[:, None] @ world[:, skin["joints"]] @ ibm[None]  # (K, J, 4, 4)
    pos = acc[prim["attributes"]["POSITION"]].astype(np.float64)
    n_v, n_j = len(pos), len(skin["joints"])
    dense = np.zeros((n_v, n_j))
    s = 0
    while f"JOINTS_{s}" in prim["attributes"]:
        jn = acc[prim["attributes"][f"JOINTS_{s}"]].astype(np.int64)
        wt = acc[prim["attributes"][f"WEIGHTS_{s}"]].astype(np.float64)
        np.add.at(dense, (np.repeat(np.arange(n_v), 4), jn.reshape(-1)), wt.reshape(-1))
        s += 1
    homog = np.concatenate([pos, np.ones((n_v, 1))], 1)
    skin_bind = (dense[:, :, None] * homog[:, None, :]).reshape(n_v, -1)  # (V, 4 J)
    rows = joint_mats[:, :, :3, :].transpose(0, 2, 1, 3).reshape(len(times) * 3, -1)  # (3 K, 4 J)
    posed = (rows @ skin_bind.T).reshape(len(times), 3, n_v).transpose(0, 2, 1)
    return times, posed @ Z_UP_TO_Y_UP_MATRIX  # glTF y-up world → our z-up world (row vectors)
