"""Write a lip-sync animation as binary glTF 2.0 (``.glb``): morph targets and a weights animation.

The file holds what the USD ``blendShapes`` variant holds (:mod:`lipsync.usd_export`): the
rest mesh, one morph target per sculpt (its displacement from the rest mesh), and an animation
whose ``weights`` channel plays the weight trajectory, one key per frame at ``t / fps``
seconds. A viewer shows ``rest + sum_k w_k(t) (sculpt_k - rest)``, the *linear* blend (the
USD point cache's exact mesh is not representable by morph targets). glTF has no audio: the
sound is copied beside the file and named in the root ``extras``.

Layout (written with pygltflib)::

    asset      {version "2.0", generator "lipsync <version>"}
    extras     {audio "<stem>.wav", fps, frames, duration_s, meters_per_unit_source, ...}
    scene 0 -> node "Character" (mesh 0; with quantize: translation + uniform scale that
                                 undo the quantisation, and a rotation for up_axis "Z")
    mesh "Face"  one triangle primitive, material "skin"
        attributes POSITION, NORMAL (rest normals, area-weighted)
        targets    [{POSITION: sparse accessor}] x K   displacements of the moving vertices only
        weights    [0] * K
        extras     {targetNames: [names]}          (the de facto convention three.js, Blender and
                                                    Babylon.js read for morph target names)
    animations[0] "<name>"  sampler LINEAR: input (T,) seconds, output (T*K,) weights
                            channel: node 0, path "weights"

Units are metres (glTF's), so positions are the mesh's scaled by ``meters_per_unit``; +Y up.

Small files for large characters. A morph target stores only the vertices it moves (a
*sparse* accessor: sorted vertex ids and their displacements; all other vertices are zero).
With ``quantize`` (the default) the file uses ``KHR_mesh_quantization``: positions and
displacements are normalised 16-bit integers in a cube of half-side ``s`` about the centre
``c`` of the bounds (the node's scale ``s`` and translation ``c`` map them back: a step of
``s / 32767``, 5 micrometres on the 34 cm tall ICT head), normals normalised 16-bit integers, and a
vertex whose displacement rounds to zero is left out of its target. The animation stays
float32 (weights need not lie in [0, 1]). :func:`read_glb` reads a file back.
"""

import json
from pathlib import Path

import numpy as np

from lipsync.atomic import atomic_path
from lipsync.errors import InputError

QUANTIZATION = "KHR_mesh_quantization"
GLB_MAGIC = b"glTF"
_FLOAT, _BYTE, _SHORT, _USHORT, _UINT = 5126, 5120, 5122, 5123, 5125
_DTYPES = {_FLOAT: np.float32, _BYTE: np.int8, _SHORT: np.int16, _USHORT: np.uint16, _UINT: np.uint32,
           5121: np.uint8}
_WIDTH = {"SCALAR": 1, "VEC3": 3}
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_I16 = 32767


def write_glb(path, rest_points, faces, blendshapes, weights, fps, *, audio_path=None, audio_name=None,
              meters_per_unit=0.01, up_axis="Y", custom_data=None, blendshapes_are_offsets=False, quantize=True,
              animation_name="lipsync", color=(0.80, 0.62, 0.55)):
    """Write a morph-target animation as a binary glTF 2.0 file (layout in the module docstring).

    Parameters
    ----------
    path : str or os.PathLike
        Output ``.glb``, written atomically. The audio is copied beside it as
        ``<stem><suffix>`` (``.wav``, ``.mp3`` or ``.m4a``; other sound is transcoded to WAV).
    rest_points : (n, 3) array_like of float
        Rest mesh, in mesh units (see ``meters_per_unit``).
    faces : (m, 3) array_like of int
        Triangles, counter-clockwise seen from outside.
    blendshapes : dict of str -> (n, 3) array_like of float
        Sculpt per name (vertex positions), or displacements from ``rest_points`` when
        ``blendshapes_are_offsets``. One morph target each, in this order.
    weights : (T, K) array_like of float
        Weight of each blendshape at frame t (time t / fps).
    fps : float
        Frames per second of ``weights``.
    audio_path : str or os.PathLike, optional
        Sound that starts with frame 0; copied beside the file and named in ``extras.audio``.
    audio_name : str, optional
        File name of that copy (default ``<stem><suffix>``; files of one line can share one).
    meters_per_unit : float
        Mesh unit in metres; the file is in metres.
    up_axis : {"Y", "Z"}
        The mesh's up axis; "Z" adds the rotation to glTF's +Y up.
    custom_data : dict, optional
        JSON-serialisable provenance added to the root ``extras`` (not the keys the writer sets).
    blendshapes_are_offsets : bool
    quantize : bool
        ``KHR_mesh_quantization`` (module docstring); False writes float32 throughout.
    animation_name : str
    color : (3,) float
        Base colour of the material, linear RGB in [0, 1].

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    InputError
        Not a ``.glb`` path, output folder not writable, unreadable audio, shapes that do not
        match, NaN/inf values, faces out of range, fps not positive, custom data that is not
        JSON or sets a key of the writer. Nothing is written then.
    """
    from lipsync import __version__
    from lipsync.usd_export import PLAYABLE_AUDIO, check_audio, check_writable, copy_audio

    path = Path(path)
    if path.suffix.lower() != ".glb":
        raise InputError("output must end in .glb", path)
    rest = np.asarray(rest_points, dtype=np.float64)
    if rest.ndim != 2 or rest.shape[1] != 3 or len(rest) == 0 or not np.isfinite(rest).all():
        raise InputError(f"rest_points must be finite with shape (n, 3), got {rest.shape}", path)
    n = len(rest)
    faces = _check_faces(faces, n, path)
    names, offsets = _check_shapes(blendshapes, rest, blendshapes_are_offsets, path)
    W = np.asarray(weights, dtype=np.float64)
    if W.ndim != 2 or W.shape[1] != len(names) or len(W) == 0:
        raise InputError(f"weights must have shape (T, {len(names)}), got {W.shape}", path)
    if not np.isfinite(W).all():
        raise InputError("weights contain NaN or inf", path)
    fps = _positive(fps, "fps", path)
    scale = _positive(meters_per_unit, "meters_per_unit", path)
    if up_axis not in ("Y", "Z"):
        raise InputError(f"up_axis must be 'Y' or 'Z', got {up_axis!r}", path)
    audio = None if audio_path is None else check_audio(audio_path)
    check_writable(path.parent)
    if audio is None:
        audio_name = None
    elif audio_name is None:
        audio_name = path.stem + (audio.suffix if audio.suffix.lower() in PLAYABLE_AUDIO else ".wav")
    elif Path(audio_name).name != audio_name or Path(audio_name).suffix.lower() not in PLAYABLE_AUDIO:
        raise InputError(f"audio_name must be a file name ending in {', '.join(PLAYABLE_AUDIO)}, "
                         f"got {audio_name!r}", path)
    extras = {"generator": "lipsync", "fps": fps, "frames": int(len(W)), "duration_s": len(W) / fps,
              "meters_per_unit_source": scale, "audio": audio_name}
    clash = sorted(set(custom_data or {}) & set(extras))
    if clash:
        raise InputError(f"custom_data may not set {clash} (the writer sets them)", path)
    extras.update(custom_data or {})
    try:
        json.dumps(extras, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise InputError(f"custom_data is not JSON-serialisable ({exc})", path) from None

    gltf = _build(rest * scale, faces, names, offsets * scale, W.astype(np.float32), fps, quantize,
                  up_axis, animation_name, color)
    gltf.asset.generator = f"lipsync {__version__}"
    gltf.extras = extras
    data = b"".join(gltf.save_to_bytes())
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(data)
        if audio is not None:
            copy_audio(audio, path.parent / audio_name)
    return path


def write_sculpts_glb(path, sculpts, weights, fps, **kwargs):
    """A line's ``.glb`` from a sculpts file's content: one morph target per key-shape sculpt.

    Parameters
    ----------
    path : str or os.PathLike
    sculpts : dict
        :func:`lipsync.sculpts.load_sculpts` (``rest``, ``faces``, ``sculpts``, ``meters_per_unit``).
    weights : (T, K) array_like of float
        Key-shape weights per frame (the synthesised trajectory).
    fps : float
    **kwargs
        ``audio_path``, ``custom_data`` and the other options of :func:`write_glb`.

    Returns
    -------
    pathlib.Path
    """
    from lipsync.weights_export import sculpt_names

    names = sculpt_names(len(sculpts["sculpts"]))
    return write_glb(path, sculpts["rest"], sculpts["faces"], dict(zip(names, sculpts["sculpts"])), weights, fps,
                     meters_per_unit=float(sculpts["meters_per_unit"]), **kwargs)


def write_arkit_glb(path, sculpts, rig, weights, fps, **kwargs):
    """A line's ARKit ``.glb``: the rig's ARKit-named blendshapes as morph targets, played by the
    ARKit weights of the line (:func:`lipsync.weights_export.arkit_weights`).

    Parameters
    ----------
    path : str or os.PathLike
    sculpts : dict
        :func:`lipsync.sculpts.load_sculpts` of an ARKit-drafted character (its ``weights``
        (K, B) and ``weight_names`` (B,), ``neutral_index``, rest mesh and faces).
    rig : (names, deltas)
        :func:`lipsync.drafting.load_rig`: B ARKit names and their (B, n, 3) displacements.
    weights : (T, K) array_like of float
        Key-shape weights per frame.
    fps : float
    **kwargs
        As :func:`write_glb`.

    Returns
    -------
    (T, B) ndarray
        The ARKit weights written.

    Raises
    ------
    InputError
        The rig's names differ from the sculpts' ``weight_names``, and as :func:`write_glb`.
    """
    from lipsync.weights_export import arkit_weights

    names, deltas = rig
    if [str(n) for n in names] != [str(n) for n in sculpts["weight_names"]]:
        raise InputError(f"the rig's blendshapes {list(names)[:4]}... are not the ones the sculpts were drafted "
                         f"from ({[str(n) for n in sculpts['weight_names']][:4]}...)", path)
    a = arkit_weights(weights, sculpts["weights"], int(sculpts["neutral_index"]), source=path)
    write_glb(path, sculpts["rest"], sculpts["faces"], dict(zip(map(str, names), deltas)), a, fps,
              meters_per_unit=float(sculpts["meters_per_unit"]), blendshapes_are_offsets=True,
              animation_name="arkit", **kwargs)
    return a


# ---------------------------------------------------------------- building the file


class _Blob:
    """The binary chunk: buffer views appended at 4-byte boundaries."""

    def __init__(self, gltf):
        self.gltf, self.parts, self.size = gltf, [], 0

    def view(self, array, target=None, stride=None):
        import pygltflib

        data = np.ascontiguousarray(array).tobytes()
        pad = -self.size % 4
        self.parts.append(b"\0" * pad + data)
        self.size += pad
        self.gltf.bufferViews.append(pygltflib.BufferView(buffer=0, byteOffset=self.size, byteLength=len(data),
                                                          target=target, byteStride=stride))
        self.size += len(data)
        return len(self.gltf.bufferViews) - 1

    def accessor(self, array, kind, normalized=False, target=None, stride=None, bounds=False):
        """An accessor of ``array`` ((count, width) or (count,)); ``stride`` pads VEC3 rows."""
        import pygltflib

        array = np.asarray(array)
        count = len(array)
        rows = array.reshape(count, -1)
        packed = rows
        if stride is not None and stride > rows.itemsize * rows.shape[1]:
            packed = np.zeros((count, stride // rows.itemsize), dtype=rows.dtype)
            packed[:, :rows.shape[1]] = rows
        acc = pygltflib.Accessor(bufferView=self.view(packed, target, stride), componentType=_component(array),
                                 normalized=normalized or None, count=count, type=kind)
        if bounds:
            acc.min, acc.max = _bounds(rows)
        return self._add(acc)

    def sparse(self, values, ids, n, normalized=False):
        """A VEC3 accessor of ``n`` zeros but ``values`` (m, 3) at the sorted vertex ``ids``."""
        import pygltflib

        id_type = np.uint16 if n <= 65535 else np.uint32
        # the bounds of the whole accessor: the vertices left out are zeros
        full_min, full_max = _bounds(np.vstack([values, np.zeros((1, 3), values.dtype)]) if len(ids) < n
                                     else values)
        acc = pygltflib.Accessor(byteOffset=None, componentType=_component(values), normalized=normalized or None,
                                 count=n, type="VEC3", min=full_min, max=full_max)
        acc.sparse = pygltflib.Sparse(
            count=len(ids),
            indices=pygltflib.AccessorSparseIndices(bufferView=self.view(ids.astype(id_type)),
                                                    componentType=_USHORT if id_type is np.uint16 else _UINT),
            values=pygltflib.AccessorSparseValues(bufferView=self.view(values)))
        return self._add(acc)

    def _add(self, accessor):
        self.gltf.accessors.append(accessor)
        return len(self.gltf.accessors) - 1


def _build(rest, faces, names, offsets, weights, fps, quantize, up_axis, animation_name, color):
    import pygltflib

    gltf = pygltflib.GLTF2(asset=pygltflib.Asset(version="2.0"), scene=0)
    blob = _Blob(gltf)
    n = len(rest)
    normals = vertex_normals(rest, faces)
    node = pygltflib.Node(name="Character", mesh=0)
    if up_axis == "Z":  # -90 degrees about X takes +Z up to +Y up
        node.rotation = [-np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5)]
    if quantize:
        lo, hi = rest.min(axis=0), rest.max(axis=0)
        centre = (lo + hi) / 2
        half = max(float(np.abs(rest - centre).max()), float(np.abs(offsets).max(initial=0.0))) or 1.0
        position = blob.accessor(_quantize(rest - centre, half, _I16), "VEC3", normalized=True,
                                 target=_ARRAY_BUFFER, stride=8, bounds=True)
        # 16-bit normals: 8-bit ones (the extension allows them) mottle the shading of a smooth face
        normal = blob.accessor(_quantize(normals, 1.0, _I16), "VEC3", normalized=True, target=_ARRAY_BUFFER,
                               stride=8)
        if up_axis == "Z":  # the node rotates the dequantised mesh: translate by the rotated centre
            centre = np.array([centre[0], centre[2], -centre[1]])
        node.translation, node.scale = [float(c) for c in centre], [half] * 3
        gltf.extensionsUsed = gltf.extensionsRequired = [QUANTIZATION]
    else:
        position = blob.accessor(rest.astype(np.float32), "VEC3", target=_ARRAY_BUFFER, bounds=True)
        normal = blob.accessor(normals.astype(np.float32), "VEC3", target=_ARRAY_BUFFER)
    index_type = np.uint16 if n <= 65535 else np.uint32
    indices = blob.accessor(faces.ravel().astype(index_type), "SCALAR", target=_ELEMENT_ARRAY_BUFFER)

    targets = []
    diagonal = float(np.linalg.norm(rest.max(axis=0) - rest.min(axis=0))) or 1.0
    for offset in offsets:
        if quantize:
            values = _quantize(offset, half, _I16)
            moving = np.flatnonzero((values[:, 0] != 0) | (values[:, 1] != 0) | (values[:, 2] != 0))
        else:
            values = offset.astype(np.float32)
            moving = np.flatnonzero(np.linalg.norm(offset, axis=1) > 1e-7 * diagonal)
        if moving.size == 0:  # a sparse accessor needs one entry; a zero displacement is harmless
            moving = np.array([0])
        targets.append(pygltflib.Attributes(
            POSITION=blob.sparse(values[moving], moving, n, normalized=quantize)))

    primitive = pygltflib.Primitive(attributes=pygltflib.Attributes(POSITION=position, NORMAL=normal),
                                    indices=indices, material=0, mode=4, targets=targets)
    gltf.meshes = [pygltflib.Mesh(name="Face", primitives=[primitive], weights=[0.0] * len(names),
                                  extras={"targetNames": list(names)})]
    gltf.materials = [pygltflib.Material(
        name="skin", doubleSided=True,
        pbrMetallicRoughness=pygltflib.PbrMetallicRoughness(baseColorFactor=[*map(float, color), 1.0],
                                                           metallicFactor=0.0, roughnessFactor=0.6))]
    gltf.nodes = [node]
    gltf.scenes = [pygltflib.Scene(name="Scene", nodes=[0])]

    times = (np.arange(len(weights)) / fps).astype(np.float32)
    time_accessor = blob.accessor(times, "SCALAR", bounds=True)
    weight_accessor = blob.accessor(weights.ravel(), "SCALAR")
    gltf.animations = [pygltflib.Animation(
        name=animation_name,
        samplers=[pygltflib.AnimationSampler(input=time_accessor, output=weight_accessor, interpolation="LINEAR")],
        channels=[pygltflib.AnimationChannel(sampler=0, target=pygltflib.AnimationChannelTarget(node=0,
                                                                                            path="weights"))])]
    data = b"".join(blob.parts)
    gltf.buffers = [pygltflib.Buffer(byteLength=len(data))]
    gltf.set_binary_blob(data)
    return gltf


def vertex_normals(V, F):
    """Unit vertex normals (n, 3): area-weighted sums of the triangle normals (zero if none)."""
    V, F = np.asarray(V, dtype=np.float64), np.asarray(F)
    face_n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])  # length = 2 x area
    ids = F.T.ravel()  # np.bincount sums per vertex many times faster than np.add.at
    N = np.stack([np.bincount(ids, np.tile(face_n[:, d], 3), minlength=len(V)) for d in range(3)], axis=1)
    length = np.linalg.norm(N, axis=1, keepdims=True)
    return np.divide(N, length, out=np.zeros_like(N), where=length > 0)


def _quantize(values, half, top=32767):
    """Normalised 16-bit integers: round(values / half * top), clipped to [-top, top]."""
    return np.clip(np.rint(np.asarray(values) / half * top), -top, top).astype(np.int16)


def _component(array):
    for code, dtype in _DTYPES.items():
        if np.asarray(array).dtype == dtype:
            return code
    raise TypeError(f"no glTF component type for {np.asarray(array).dtype}")


def _bounds(rows):
    """Per-component min and max of (count, width) rows, as glTF lists."""
    # numpy reduces the columns of a transposed copy far faster than along the rows of (n, 3)
    columns = np.ascontiguousarray(np.asarray(rows).reshape(len(rows), -1).T)
    kind = int if np.issubdtype(columns.dtype, np.integer) else float  # integer bounds: the stored integers
    return columns.min(axis=1).astype(kind).tolist(), columns.max(axis=1).astype(kind).tolist()


# ---------------------------------------------------------------- checks of the input


def _positive(value, what, path):
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{what} must be a number, got {value!r}", path) from None
    if not (np.isfinite(value) and value > 0):
        raise InputError(f"{what} must be positive and finite, got {value}", path)
    return value


def _check_faces(faces, n, path):
    F = np.asarray(faces)
    if F.ndim != 2 or F.shape[1] != 3 or len(F) == 0 or not np.issubdtype(F.dtype, np.integer):
        raise InputError(f"faces must be an (m, 3) integer array of triangles, got {F.dtype} {F.shape}", path)
    if F.min() < 0 or F.max() >= n:
        raise InputError(f"faces hold vertex ids outside [0, {n})", path)
    return F


def _check_shapes(blendshapes, rest, are_offsets, path):
    if not isinstance(blendshapes, dict) or not blendshapes:
        raise InputError("blendshapes must be a non-empty dict name -> (n, 3) array", path)
    names = [str(k) for k in blendshapes]
    if len(set(names)) != len(names) or any(not nm.strip() for nm in names):
        raise InputError("blendshape names must be unique and not empty", path)
    offsets = np.empty((len(names), *rest.shape))
    for k, (name, shape) in enumerate(blendshapes.items()):
        shape = np.asarray(shape, dtype=np.float64)
        if shape.shape != rest.shape or not np.isfinite(shape).all():
            raise InputError(f"blendshape {name!r} must be finite with shape {rest.shape}, got {shape.shape}", path)
        offsets[k] = shape if are_offsets else shape - rest
    return names, offsets


# ---------------------------------------------------------------- reading back


def read_glb(path):
    """Read a file of :func:`write_glb` back (any single-mesh, single-animation glb with morph targets).

    Returns
    -------
    dict
        ``rest`` (n, 3) float64 and ``offsets`` (K, n, 3) float64: positions and target
        displacements in the node's frame (its translation and scale applied: metres, +Y up
        unless the node rotates); ``faces`` (m, 3) int; ``names`` (K,) list of str (the mesh's
        ``extras.targetNames``); ``times`` (T,) float seconds and ``weights`` (T, K) float;
        ``extras`` (the root ``extras``); ``extensions`` (``extensionsUsed``); ``gltf`` (the
        pygltflib object).

    Raises
    ------
    InputError
        Missing file, not a binary glTF, or no mesh with morph targets.
    """
    import pygltflib

    path = Path(path)
    try:
        head = path.read_bytes()[:4]
    except OSError as exc:
        raise InputError(f"cannot read the glTF file: {exc.strerror}", path) from None
    if head != GLB_MAGIC:
        raise InputError("not a binary glTF (.glb) file", path)
    gltf = pygltflib.GLTF2.load_binary(str(path))
    blob = gltf.binary_blob()
    if not gltf.meshes or not gltf.meshes[0].primitives[0].targets:
        raise InputError("the file has no mesh with morph targets", path)
    node = next(nd for nd in gltf.nodes if nd.mesh == 0)
    scale = np.asarray(node.scale if node.scale else [1.0, 1.0, 1.0])
    shift = np.asarray(node.translation if node.translation else [0.0, 0.0, 0.0])
    prim = gltf.meshes[0].primitives[0]
    rest = _read_accessor(gltf, blob, prim.attributes.POSITION) * scale + shift
    offsets = np.stack([_read_accessor(gltf, blob, _get(t, "POSITION")) * scale for t in prim.targets])
    faces = _read_accessor(gltf, blob, prim.indices).astype(np.int64).reshape(-1, 3)
    names = list((gltf.meshes[0].extras or {}).get("targetNames", [f"target_{k}" for k in range(len(offsets))]))
    times = weights = None
    if gltf.animations:
        sampler = gltf.animations[0].samplers[0]
        times = _read_accessor(gltf, blob, sampler.input).astype(np.float64)
        weights = _read_accessor(gltf, blob, sampler.output).astype(np.float64).reshape(len(times), -1)
    return {"rest": rest, "offsets": offsets, "faces": faces, "names": names, "times": times,
            "weights": weights, "extras": gltf.extras or {}, "extensions": list(gltf.extensionsUsed or []),
            "gltf": gltf}


def _read_accessor(gltf, blob, index):
    """An accessor's values as float64 (count, width) or (count,), sparse and normalised ones resolved."""
    acc = gltf.accessors[index]
    dtype = np.dtype(_DTYPES[acc.componentType])
    width = _WIDTH[acc.type]
    if acc.bufferView is None:
        out = np.zeros((acc.count, width), dtype=dtype)
    else:
        out = _view_rows(gltf, blob, acc.bufferView, acc.byteOffset or 0, acc.count, width, dtype)
    if acc.sparse is not None:
        sp = acc.sparse
        ids = _view_rows(gltf, blob, sp.indices.bufferView, sp.indices.byteOffset or 0, sp.count, 1,
                         np.dtype(_DTYPES[sp.indices.componentType]))[:, 0]
        out = out.copy()
        out[ids] = _view_rows(gltf, blob, sp.values.bufferView, sp.values.byteOffset or 0, sp.count, width, dtype)
    values = out.astype(np.float64)
    if acc.normalized:
        values = np.maximum(values / np.iinfo(dtype).max, -1.0)
    return values[:, 0] if width == 1 else values


def _view_rows(gltf, blob, view_index, offset, count, width, dtype):
    view = gltf.bufferViews[view_index]
    start = (view.byteOffset or 0) + offset
    stride = view.byteStride or width * dtype.itemsize
    rows = np.lib.stride_tricks.as_strided(
        np.frombuffer(blob, dtype=dtype, offset=start, count=(count - 1) * stride // dtype.itemsize + width),
        shape=(count, width), strides=(stride, dtype.itemsize))
    return np.array(rows)


def _get(obj, key):
    """A field of a pygltflib object or of the plain dict it leaves in place on loading."""
    return obj[key] if isinstance(obj, dict) else getattr(obj, key)
