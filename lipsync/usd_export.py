"""Write a lip-sync animation as a USD animated mesh, with blendshapes and audio.

File layout (``.usda``, ``.usdc`` or ``.usdz``, chosen by the suffix)::

    #usda 1.0
    (
        defaultPrim = "Character"
        upAxis = "Y"                      # or "Z"
        metersPerUnit = 0.01              # ICT-FaceKit is in centimetres
        timeCodesPerSecond = fps
        framesPerSecond = fps
        startTimeCode = start_frame
        endTimeCode = start_frame + T - 1
        customLayerData = {
            string lipsyncVersion = "0.1.0"
            ...                           # the caller's custom_data (hashes, utterance id, text)
        }
    )
    def Xform "Character" (kind = "component"
                           variants = {string animation = "pointCache"})   # only with blendshapes
    {
        # without blendshapes the point cache mesh is a plain child; with blendshapes it lives
        # in the variant "pointCache" of the variant set "animation", and the UsdSkel version
        # in the variant "blendShapes", so a viewer never deforms the face twice.
        def Mesh "Face"                   # variant pointCache
        {
            faceVertexCounts, faceVertexIndices, subdivisionScheme = "none"   (authored once)
            point3f[] points.timeSamples  # one sample per frame, time code start_frame + t
            float3[] extent.timeSamples
        }
        def SkelRoot "FaceRig"            # variant blendShapes
        {                                 # extent.timeSamples: bounds of the blend
            def Mesh "Face" (SkelBindingAPI)
            {
                points = rest_points, extent = rest extent
                skel:blendShapes = [names], skel:blendShapeTargets = [<BlendShape children>]
                skel:skeleton = <../Skel>
                def BlendShape "<name>" { offsets, pointIndices }   # sparse: moving vertices only
            }
            def Skeleton "Skel" (SkelBindingAPI)   # one identity joint "root": UsdSkel binds
            {                                      # blendshape weights through a skeleton
                skel:animationSource = <../Anim>
            }
            def SkelAnimation "Anim" { blendShapes = [names]; float[] blendShapeWeights.timeSamples }
        }
        def SpatialAudio "Audio"          # when audio_path is given
        {
            asset filePath = @./<stem>.wav@   # (or .mp3/.m4a) next to the USD (inside a .usdz)
            auralMode = "nonSpatial", playbackMode = "onceFromStart", startTime = start_frame
        }
    }

The UsdSkel variant plays the *linear* blend of the sculpts with the given weights; the point
cache holds the exact per-frame mesh (nonlinear blend + Poisson solve), so the two agree only
as far as the solve is linear. The point cache is the default selection.
"""

import os
import shutil
from pathlib import Path

import numpy as np

from lipsync.atomic import atomic_path, temporary_dir
from lipsync.errors import InputError

ROOT = "Character"
MESH = "Face"
RIG = "FaceRig"
VARIANT_SET = "animation"
# the only audio a .usdz may hold (and what USD viewers play); anything else becomes WAV
PLAYABLE_AUDIO = (".wav", ".mp3", ".m4a")


def write_animated_mesh(
    path,
    points,
    face_vertex_counts,
    face_vertex_indices,
    fps,
    *,
    rest_points=None,
    blendshapes=None,
    weights=None,
    audio_path=None,
    up_axis="Y",
    meters_per_unit=0.01,
    start_frame=0,
    custom_data=None,
    blendshapes_are_offsets=False,
):
    """Write an animated mesh (point cache, optional UsdSkel blendshapes, optional audio).

    Parameters
    ----------
    path : str or os.PathLike
        Output ``.usda``, ``.usdc`` or ``.usdz``. Written atomically; for ``.usda``/``.usdc``
        the audio is copied next to it as ``<stem><audio suffix>`` (inside a ``.usdz``).
        Audio other than WAV/MP3/M4A (e.g. FLAC, or a video's sound) is transcoded to
        16-bit WAV ``<stem>.wav``.
    points : (T, n, 3) array_like of float
        Mesh vertex positions per frame, in scene units (see ``meters_per_unit``).
    face_vertex_counts : (m,) array_like of int, or None
        Number of vertices of each face (3 or more); None when ``face_vertex_indices`` is
        an (m, k) array of faces with k vertices each (e.g. triangles ``F``).
    face_vertex_indices : (sum(face_vertex_counts),) or (m, k) array_like of int
        Vertex ids of all faces, concatenated, counter-clockwise (right-handed).
    fps : float
        Frames per second; stage ``timeCodesPerSecond`` and ``framesPerSecond``.
    rest_points : (n, 3) array_like of float, optional
        Neutral mesh; required with ``blendshapes`` (the skinned mesh's rest pose).
    blendshapes : dict of str -> (n, 3) array_like, optional
        Sculpt per key-shape (full vertex positions), or offsets from ``rest_points`` when
        ``blendshapes_are_offsets``. Adds the ``blendShapes`` variant.
    weights : (T, K) array_like of float, optional
        Blendshape weights per frame, columns in the order of ``blendshapes``.
    audio_path : str or os.PathLike, optional
        Sound file to attach as a ``UsdMedia.SpatialAudio`` starting at the first frame.
    up_axis : {"Y", "Z"}
    meters_per_unit : float
        Scene unit in metres (0.01: centimetres).
    start_frame : int
        Time code of the first frame.
    custom_data : dict, optional
        Provenance stored in the layer's ``customLayerData`` (str/int/float/bool values,
        lists of those, or nested dicts), next to ``lipsyncVersion``.
    blendshapes_are_offsets : bool
        Whether the ``blendshapes`` values are offsets rather than sculpt positions.

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    InputError
        Output folder not writable, audio file unreadable, NaN/inf points, shape mismatches,
        bad metadata values.
    """
    from pxr import Sdf, Usd, UsdUtils

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".usda", ".usdc", ".usdz"):
        raise InputError("output must end in .usda, .usdc or .usdz", path)
    points = _check_points(points, path)
    T, n, _ = points.shape
    counts, indices = _check_topology(face_vertex_counts, face_vertex_indices, n, path)
    fps = float(fps)
    if not np.isfinite(fps) or fps <= 0:
        raise InputError(f"fps must be a positive number, got {fps}", path)
    if up_axis not in ("Y", "Z"):
        raise InputError(f"up_axis must be 'Y' or 'Z', got {up_axis!r}", path)
    if not (np.isfinite(meters_per_unit) and meters_per_unit > 0):
        raise InputError(f"meters_per_unit must be positive, got {meters_per_unit}", path)
    shapes = None
    if blendshapes is not None:
        shapes = _check_blendshapes(
            blendshapes, weights, rest_points, blendshapes_are_offsets, T, n, path
        )
    elif weights is not None:
        raise InputError("weights given without blendshapes", path)
    layer_data = _custom_layer_data(custom_data, path)
    audio = None if audio_path is None else check_audio(audio_path)
    check_writable(path.parent)
    audio_name = None if audio is None else path.stem + (
        audio.suffix if audio.suffix.lower() in PLAYABLE_AUDIO else ".wav"
    )

    stage = Usd.Stage.CreateInMemory(f"{path.stem}.usda")
    _author_stage(stage, points, counts, indices, fps, up_axis, meters_per_unit,
                  int(start_frame), layer_data, shapes, audio_name)
    path.parent.mkdir(parents=True, exist_ok=True)

    if suffix != ".usdz":
        with atomic_path(path) as tmp:
            if not stage.GetRootLayer().Export(str(tmp)):
                raise InputError("USD could not write the file", path)
            _readable(tmp)
            if audio is not None:
                copy_audio(audio, path.parent / audio_name)
        return path

    # A .usdz is a zip of a root layer and its dependencies: write both into a scratch
    # folder and let UsdUtils package them (it resolves @./audio@ relative to the layer).
    scratch = temporary_dir(path)
    try:
        layer = scratch / f"{path.stem}.usdc"
        if not stage.GetRootLayer().Export(str(layer)):
            raise InputError("USD could not write the file", path)
        if audio is not None:
            copy_audio(audio, scratch / audio_name)
        with atomic_path(path) as tmp:
            if not UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(layer)), str(tmp)):
                raise InputError("UsdUtils could not package the .usdz", path)
            _readable(tmp)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    return path


def _author_stage(stage, points, counts, indices, fps, up_axis, mpu, start, layer_data,
                  shapes, audio_name):
    from pxr import Kind, Sdf, Usd, UsdGeom, UsdMedia

    T = points.shape[0]
    stage.SetTimeCodesPerSecond(fps)
    stage.SetFramesPerSecond(fps)
    stage.SetStartTimeCode(start)
    stage.SetEndTimeCode(start + T - 1)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y if up_axis == "Y" else UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, mpu)
    stage.GetRootLayer().customLayerData = layer_data

    root = UsdGeom.Xform.Define(stage, f"/{ROOT}").GetPrim()
    stage.SetDefaultPrim(root)
    Usd.ModelAPI(root).SetKind(Kind.Tokens.component)

    if shapes is None:
        _author_point_cache(stage, points, counts, indices, start)
    else:
        vset = root.GetVariantSets().AddVariantSet(VARIANT_SET)
        for name, author in (
            ("pointCache", lambda: _author_point_cache(stage, points, counts, indices, start)),
            ("blendShapes", lambda: _author_skel(stage, counts, indices, start, *shapes)),
        ):
            vset.AddVariant(name)
            vset.SetVariantSelection(name)
            with vset.GetVariantEditContext():
                author()
        vset.SetVariantSelection("pointCache")

    if audio_name is not None:
        audio = UsdMedia.SpatialAudio.Define(stage, f"/{ROOT}/Audio")
        audio.CreateFilePathAttr(Sdf.AssetPath(f"./{audio_name}"))
        audio.CreateAuralModeAttr(UsdMedia.Tokens.nonSpatial)
        audio.CreatePlaybackModeAttr(UsdMedia.Tokens.onceFromStart)
        audio.CreateStartTimeAttr(Sdf.TimeCode(start))
        audio.CreateMediaOffsetAttr(0.0)


def _mesh(stage, prim_path, counts, indices):
    from pxr import UsdGeom, Vt

    mesh = UsdGeom.Mesh.Define(stage, prim_path)
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(counts))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(indices))
    # A scanned head is a polygon mesh, not a subdivision cage.
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
    return mesh


def _author_point_cache(stage, points, counts, indices, start):
    from pxr import Vt

    mesh = _mesh(stage, f"/{ROOT}/{MESH}", counts, indices)
    points_attr = mesh.CreatePointsAttr()
    extent_attr = mesh.CreateExtentAttr()
    extents = _bounds(points)
    for t in range(points.shape[0]):
        points_attr.Set(Vt.Vec3fArray.FromNumpy(points[t]), start + t)
        extent_attr.Set(Vt.Vec3fArray.FromNumpy(extents[t]), start + t)


def _bounds(points):
    """(T, n, 3) -> (T, 2, 3) float32 min and max corners."""
    # numpy reduces a (n, 3) array along n slowly; along contiguous rows it is fast
    by_axis = np.ascontiguousarray(np.swapaxes(points, 1, 2))
    return np.stack([by_axis.min(axis=2), by_axis.max(axis=2)], axis=1).astype(np.float32)


def _author_skel(stage, counts, indices, start, names, rest, offsets, weights):
    from pxr import Gf, Sdf, UsdSkel, Vt

    rig = f"/{ROOT}/{RIG}"
    root = UsdSkel.Root.Define(stage, rig)
    # A skinned mesh's own extent is its rest pose; the SkelRoot's extent has the animated bounds
    # (of the linear blend UsdSkel computes) so that viewers do not cull an open jaw.
    hint = root.CreateExtentAttr()
    flat = offsets.reshape(len(offsets), -1)
    for t0 in range(0, len(weights), 64):
        blend = (rest.ravel() + weights[t0:t0 + 64] @ flat).reshape(-1, len(rest), 3)
        for t, bounds in enumerate(_bounds(blend), start=t0):
            hint.Set(Vt.Vec3fArray.FromNumpy(bounds), start + t)
    mesh = _mesh(stage, f"{rig}/{MESH}", counts, indices)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(rest))
    mesh.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([rest.min(0), rest.max(0)])))

    prim_names = _unique_identifiers(names)
    targets = []
    scale = float(np.linalg.norm(rest.max(0) - rest.min(0))) or 1.0
    for prim_name, offset in zip(prim_names, offsets):
        shape = UsdSkel.BlendShape.Define(stage, f"{rig}/{MESH}/{prim_name}")
        moving = np.flatnonzero(np.linalg.norm(offset, axis=1) > 1e-7 * scale)
        if moving.size == 0:  # an empty pointIndices would mean "all points"
            moving = np.array([0])
        shape.CreateOffsetsAttr(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(offset[moving])))
        shape.CreatePointIndicesAttr(Vt.IntArray.FromNumpy(moving.astype(np.int32)))
        targets.append(shape.GetPath())

    skeleton = UsdSkel.Skeleton.Define(stage, f"{rig}/Skel")
    skeleton.CreateJointsAttr(["root"])
    skeleton.CreateBindTransformsAttr(Vt.Matrix4dArray([Gf.Matrix4d(1.0)]))
    skeleton.CreateRestTransformsAttr(Vt.Matrix4dArray([Gf.Matrix4d(1.0)]))
    anim = UsdSkel.Animation.Define(stage, f"{rig}/Anim")
    anim.CreateBlendShapesAttr(list(names))
    weights_attr = anim.CreateBlendShapeWeightsAttr()
    for t in range(weights.shape[0]):
        weights_attr.Set(Vt.FloatArray.FromNumpy(weights[t]), start + t)

    UsdSkel.BindingAPI.Apply(skeleton.GetPrim()).CreateAnimationSourceRel().SetTargets(
        [anim.GetPath()]
    )
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    binding.CreateSkeletonRel().SetTargets([skeleton.GetPath()])
    binding.CreateBlendShapesAttr(list(names))
    binding.CreateBlendShapeTargetsRel().SetTargets([Sdf.Path(p) for p in targets])


def _unique_identifiers(names):
    from pxr import Tf

    out, seen = [], set()
    for name in names:
        ident = Tf.MakeValidIdentifier(name)
        base, k = ident, 1
        while ident in seen:
            ident, k = f"{base}_{k}", k + 1
        seen.add(ident)
        out.append(ident)
    return out


# ---------------------------------------------------------------- checks of the input


def _check_points(points, path):
    points = np.asarray(points)
    if not (np.issubdtype(points.dtype, np.floating) or np.issubdtype(points.dtype, np.integer)):
        raise InputError(f"points must be numbers, got {points.dtype}", path)
    if points.ndim != 3 or points.shape[2] != 3 or points.shape[0] < 1 or points.shape[1] < 1:
        raise InputError(f"points must have shape (T, n, 3), got {points.shape}", path)
    points = np.ascontiguousarray(points, dtype=np.float32)  # USD point3f
    finite = np.isfinite(points).all(axis=(1, 2))
    if not finite.all():
        bad = np.flatnonzero(~finite)
        raise InputError(f"points contain NaN or inf (or exceed float32) in frames "
                         f"{bad[:10].tolist()}", path)
    return points


def _check_topology(counts, indices, n, path):
    indices = np.asarray(indices)
    if counts is None and indices.ndim == 2:  # (m, k) faces, e.g. triangles F (m, 3)
        counts, indices = np.full(len(indices), indices.shape[1]), indices.ravel()
    counts = np.asarray(counts)
    if counts.ndim != 1 or indices.ndim != 1 or counts.size == 0:
        raise InputError("face_vertex_counts and face_vertex_indices must be non-empty 1-d", path)
    if not (np.issubdtype(counts.dtype, np.integer) and np.issubdtype(indices.dtype, np.integer)):
        raise InputError("face_vertex_counts and face_vertex_indices must be integers", path)
    if (counts < 3).any():
        raise InputError("every face needs at least 3 vertices", path)
    if counts.sum() != indices.size:
        raise InputError(
            f"face_vertex_counts sum to {counts.sum()} but there are {indices.size} indices", path
        )
    if indices.min() < 0 or indices.max() >= n:
        raise InputError(f"face_vertex_indices out of range for {n} points", path)
    return counts.astype(np.int32), indices.astype(np.int32)


def _check_blendshapes(blendshapes, weights, rest, are_offsets, T, n, path):
    if not isinstance(blendshapes, dict) or not blendshapes:
        raise InputError("blendshapes must be a non-empty dict name -> (n, 3) array", path)
    if rest is None:
        raise InputError("blendshapes need rest_points (the skinned mesh's rest pose)", path)
    rest = np.asarray(rest, dtype=np.float64)
    if rest.shape != (n, 3) or not np.isfinite(rest).all():
        raise InputError(f"rest_points must be finite with shape ({n}, 3), got {rest.shape}", path)
    names = [str(k) for k in blendshapes]
    offsets = np.empty((len(names), n, 3))
    for k, (name, shape) in enumerate(blendshapes.items()):
        shape = np.asarray(shape, dtype=np.float64)
        if shape.shape != (n, 3) or not np.isfinite(shape).all():
            raise InputError(
                f"blendshape {name!r} must be finite with shape ({n}, 3), got {shape.shape}", path
            )
        offsets[k] = shape if are_offsets else shape - rest
    if weights is None:
        raise InputError("blendshapes given without weights", path)
    weights = np.asarray(weights, dtype=np.float64)
    if weights.shape != (T, len(names)):
        raise InputError(
            f"weights must have shape (T, K) = ({T}, {len(names)}), got {weights.shape}", path
        )
    if not np.isfinite(weights).all():
        raise InputError("weights contain NaN or inf", path)
    return (names, rest.astype(np.float32), offsets.astype(np.float32),
            np.ascontiguousarray(weights, dtype=np.float32))


def _custom_layer_data(custom_data, path):
    from lipsync import __version__

    data = {} if custom_data is None else dict(custom_data)
    if "lipsyncVersion" in data:
        raise InputError("custom_data may not set 'lipsyncVersion' (the tool writes it)", path)

    def ok(value):
        if isinstance(value, (str, bool, int, float)):
            return True
        if isinstance(value, (list, tuple)):
            return all(isinstance(v, (str, bool, int, float)) for v in value)
        if isinstance(value, dict):
            return all(isinstance(k, str) and ok(v) for k, v in value.items())
        return False

    for key, value in data.items():
        if not isinstance(key, str) or not ok(value):
            raise InputError(
                f"custom_data[{key!r}] must be str/int/float/bool, a list of them or a dict", path
            )
    data = {k: (list(v) if isinstance(v, tuple) else v) for k, v in data.items()}
    return {"lipsyncVersion": __version__, **data}


def check_writable(folder):
    """Raise InputError unless ``folder`` (or its nearest existing parent) is a writable folder."""
    folder = Path(folder)
    probe = folder
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if not probe.is_dir() or not os.access(probe, os.W_OK | os.X_OK):
        raise InputError("output folder is not writable", folder)


def check_audio(audio_path):
    """``audio_path`` as a Path if it is a sound file libsndfile or ffmpeg reads, else InputError."""
    import soundfile

    audio = Path(audio_path)
    if not audio.is_file():
        raise InputError("audio file not found", audio)
    try:
        soundfile.info(str(audio))
        return audio
    except Exception:
        pass
    try:  # e.g. .m4a, which libsndfile cannot read
        import av

        with av.open(str(audio)) as container:
            if not container.streams.audio:
                raise InputError("file has no audio stream", audio)
    except InputError:
        raise
    except Exception as exc:
        raise InputError(f"audio file unreadable ({exc})", audio) from None
    return audio


def copy_audio(src, dest):
    """Copy ``src`` to ``dest`` atomically, or transcode it to WAV when ``dest`` is a .wav."""
    if dest.exists() and os.path.samefile(src, dest):
        return
    with atomic_path(dest) as tmp:
        if dest.suffix.lower() == src.suffix.lower():
            shutil.copyfile(src, tmp)
        else:
            _transcode_to_wav(src, tmp)
        _readable(tmp)


def _transcode_to_wav(src, dest):
    import soundfile

    try:
        data, rate = soundfile.read(str(src), always_2d=True)
    except Exception:  # not a libsndfile format (e.g. a video's audio track): ffmpeg
        import av

        with av.open(str(src)) as container:
            stream = container.streams.audio[0]
            rate = stream.rate
            resampler = av.AudioResampler(format="flt", layout="mono" if stream.channels == 1
                                          else "stereo", rate=rate)
            frames = [f for frame in container.decode(stream) for f in resampler.resample(frame)]
            frames += resampler.resample(None)
        channels = 1 if stream.channels == 1 else 2
        data = np.concatenate([f.to_ndarray().reshape(-1, channels) for f in frames])
    soundfile.write(str(dest), data, rate, format="WAV", subtype="PCM_16")


def _readable(tmp):
    """Give a temporary file (created 0600) the usual permissions of a new file."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)


# ---------------------------------------------------------------- reading back


def read_points(path):
    """Read the point cache back.

    Parameters
    ----------
    path : str or os.PathLike
        A file written by :func:`write_animated_mesh`.

    Returns
    -------
    (T, n, 3) ndarray of float32
        Points at every authored time sample of ``/Character/Face`` (variant pointCache).
    """
    from pxr import Usd

    stage = _open(path)
    vsets = stage.GetPrimAtPath(f"/{ROOT}").GetVariantSets()
    if vsets.HasVariantSet(VARIANT_SET):
        vsets.GetVariantSet(VARIANT_SET).SetVariantSelection("pointCache")
    attr = stage.GetPrimAtPath(f"/{ROOT}/{MESH}").GetAttribute("points")
    times = attr.GetTimeSamples() or [Usd.TimeCode.Default()]
    return np.stack([np.asarray(attr.Get(t), dtype=np.float32) for t in times])


def read_metadata(path):
    """Stage metadata and provenance of a written file.

    Returns
    -------
    dict
        ``fps`` (timeCodesPerSecond), ``frames_per_second``, ``start``, ``end`` (time codes),
        ``up_axis``, ``meters_per_unit``, ``default_prim``, ``custom`` (customLayerData),
        ``variants`` (names in the ``animation`` set, empty without blendshapes), ``audio``
        (the SpatialAudio ``filePath`` as authored, or None).
    """
    from pxr import UsdGeom

    stage = _open(path)
    root = stage.GetPrimAtPath(f"/{ROOT}")
    vsets = root.GetVariantSets()
    audio = stage.GetPrimAtPath(f"/{ROOT}/Audio")
    return {
        "fps": stage.GetTimeCodesPerSecond(),
        "frames_per_second": stage.GetFramesPerSecond(),
        "start": stage.GetStartTimeCode(),
        "end": stage.GetEndTimeCode(),
        "up_axis": str(UsdGeom.GetStageUpAxis(stage)),
        "meters_per_unit": UsdGeom.GetStageMetersPerUnit(stage),
        "default_prim": str(stage.GetDefaultPrim().GetPath()),
        "custom": dict(stage.GetRootLayer().customLayerData),
        "variants": (
            list(vsets.GetVariantSet(VARIANT_SET).GetVariantNames())
            if vsets.HasVariantSet(VARIANT_SET) else []
        ),
        "audio": audio.GetAttribute("filePath").Get().path if audio else None,
    }


def check_usd(path):
    """Validate a USD file with USD's own validators; return the problems found.

    Uses every validator registered in ``pxr.UsdValidation`` (what ``usdchecker`` runs in
    usd-core >= 25; it covers stage metadata, missing asset references, UsdSkel binding,
    geometry encapsulation and, for ``.usdz``, packaging and file types), or the older
    ``UsdUtils.ComplianceChecker`` where the framework is absent.

    Returns
    -------
    list of str
        One line per warning or error; empty when the file is clean.
    """
    from pxr import Usd, UsdUtils

    path = Path(path)
    if not path.is_file():
        raise InputError("USD file not found", path)
    try:
        from pxr import UsdValidation
    except ImportError:
        UsdValidation = None
    if UsdValidation is not None:
        registry = UsdValidation.ValidationRegistry()
        context = UsdValidation.ValidationContext(registry.GetOrLoadAllValidators())
        stage = Usd.Stage.Open(str(path))
        return [e.GetErrorAsString() for e in context.Validate(stage) if not e.HasNoError()]
    checker = UsdUtils.ComplianceChecker(arkit=False, skipARKitRootLayerCheck=False)
    checker.CheckCompliance(str(path))
    return list(checker.GetErrors()) + list(checker.GetFailedChecks()) + list(
        checker.GetWarnings()
    )


def _open(path):
    from pxr import Usd

    path = Path(path)
    if not path.is_file():
        raise InputError("USD file not found", path)
    stage = Usd.Stage.Open(str(path))
    if stage is None:
        raise InputError("not a readable USD file", path)
    return stage
