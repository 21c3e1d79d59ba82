# Per-utterance work (alignment, synthesis, export, preview) runs in batches of utterances
# (config `utterances.batch_size`, lipsync.batches): one job per utterance would spend most
# of its time starting an interpreter. Every utterance still has its own output files, and
# a sheet edit reruns only the batch that holds the edited line. The rules are defined per
# batch (Snakemake's procedural rule definition) because a batch's outputs are a list of
# files that no single wildcard pattern describes. A batch job hands its files to the next
# through a manifest (lipsync.batches): Snakemake's per-output checksums of every input
# would otherwise cost time quadratic in the batch size.

USD_EXT = config["export"]["format"]
EXPORT = config["export"]


def utterance_textgrid(utt):
    return f"{RESULTS}/utterances/{utt}.TextGrid"


def utterance_wav(utt):
    return f"{RESULTS}/utterances/{utt}.wav"


def trajectory_path(character, utt):
    return f"{RESULTS}/trajectories/{character}/{utt}.npz"


def usd_path(character, utt):
    return f"{RESULTS}/usd/{character}/{utt}.{USD_EXT}"


def preview_path(character, utt):
    return f"{RESULTS}/preview/{character}/{utt}.mp4"


def weights_csv_path(character, utt):
    return f"{RESULTS}/weights_export/{character}/{utt}.csv"


def weights_json_path(character, utt):
    return f"{RESULTS}/weights_export/{character}/{utt}.json"


def arkit_csv_path(character, utt):
    return f"{RESULTS}/weights_export/{character}/{utt}.arkit.csv"


def live_link_csv_path(character, utt):
    return f"{RESULTS}/weights_export/{character}/{utt}.livelinkface.csv"


def gltf_path(character, utt):
    return f"{RESULTS}/gltf/{character}/{utt}.glb"


def arkit_gltf_path(character, utt):
    return f"{RESULTS}/gltf/{character}/{utt}.arkit.glb"


def align_manifest(batch):
    return f"{RESULTS}/manifests/align/{batch}.tsv"


def animate_manifest(character, batch):
    return f"{RESULTS}/manifests/animate/{character}/{batch}.tsv"


def preview_manifest(character, batch):
    return f"{RESULTS}/manifests/preview/{character}/{batch}.tsv"


def sources_manifest(batch):
    return f"{RESULTS}/manifests/sources/{batch}.tsv"


def _source_files(ids):
    """'<id>.audio' / '<id>.textgrid' -> path, for the utterances of a batch that have files."""
    return {
        f"{u}.{kind}": str(path)
        for u in ids
        for kind, path in (("audio", UTTERANCES[u].audio), ("textgrid", UTTERANCES[u].textgrid))
        if path is not None
    }


# Real videos shown beside the character (held-out clips, the sheet's video column).
REFERENCE_VIDEOS = (
    reference_videos(UTTERANCES.values(), TRAINING, config["evaluation"]["hold_out_every"])
    if config["preview"]["side_by_side"] else {}
)


def _reference_videos(ids):
    return {u: str(REFERENCE_VIDEOS[u]) for u in ids if u in REFERENCE_VIDEOS}


def _animate_outputs(character, batch, ids):
    outputs = {
        "manifest": animate_manifest(character, batch),
        "trajectories": [trajectory_path(character, u) for u in ids],
        "usd": [usd_path(character, u) for u in ids],
    }
    if EXPORT["weights_csv"]:
        outputs["weights_csv"] = [weights_csv_path(character, u) for u in ids]
        outputs["weights_json"] = [weights_json_path(character, u) for u in ids]
    if EXPORT["arkit_weights"] and character in ARKIT_CHARACTERS:
        outputs["arkit_csv"] = [arkit_csv_path(character, u) for u in ids]
        outputs["live_link_csv"] = [live_link_csv_path(character, u) for u in ids]
    if EXPORT["gltf"]:
        from lipsync.player import twin_path

        outputs["gltf"] = [gltf_path(character, u) for u in ids]
        outputs["gltf_script"] = [str(twin_path(gltf_path(character, u))) for u in ids]
        if EXPORT["arkit_weights"] and character in ARKIT_CHARACTERS:
            outputs["arkit_gltf"] = [arkit_gltf_path(character, u) for u in ids]
    return outputs


def _rig_inputs(character):
    """The character's files, for the ARKit .glb (its morph targets are the rig's blendshapes)."""
    if EXPORT["gltf"] and EXPORT["arkit_weights"] and character in ARKIT_CHARACTERS:
        return [str(p) for p in character_files(CHARACTERS[character])]
    return []


def missing_batch_files():
    """Per-utterance files missing from batches that ran (whose manifest exists)."""
    def missing(manifest, files):
        return [] if not os.path.exists(manifest) else [f for f in files if not os.path.exists(f)]

    for batch, ids in UTTERANCE_BATCHES.items():
        yield from missing(align_manifest(batch), [f(u) for u in ids for f in (utterance_textgrid, utterance_wav)])
        for character in CHARACTERS:
            outputs = _animate_outputs(character, batch, ids)
            yield from missing(outputs.pop("manifest"), [f for files in outputs.values() for f in files])
            if config["preview"]["enabled"]:
                yield from missing(preview_manifest(character, batch), [preview_path(character, u) for u in ids])


for _batch, _ids in UTTERANCE_BATCHES.items():
    _sources = _source_files(_ids)

    if _sources:

        rule:
            """A batch's audio and TextGrid files, listed with their digests. Snakemake records
            the checksum of every input of a job once for each of its outputs: the alignment
            job, with three outputs an utterance, reads its sources through this list instead."""
            name:
                f"sources_{_batch}"
            input:
                list(_sources.values()),
            output:
                sources_manifest(_batch),
            params:
                sources=_sources,
                code=modules_hash("lipsync.batches"),
            localrule: True
            log:
                f"{RESULTS}/logs/sources/{_batch}.log",
            run:
                from lipsync.batches import write_manifest

                write_manifest(output[0], list(params.sources), {"file": list(params.sources.values())})
                with open(log[0], "w") as fh:
                    fh.write(f"{len(params.sources)} files listed in {output[0]}\n")

    rule:
        """A batch of utterances: phone timings and the audio of each (forced alignment,
        TextGrid, or TTS)."""
        name:
            f"align_utterances_{_batch}"
        input:
            sources=sources_manifest(_batch) if _sources else [],
        output:
            # the manifest first: Snakemake looks for a requested file among a rule's outputs
            # in order, and the manifest is what later rules ask for
            manifest=align_manifest(_batch),
            textgrids=[utterance_textgrid(u) for u in _ids],
            wavs=[utterance_wav(u) for u in _ids],
        params:
            code=code_hash("align_utterances"),
            utterances=[UTTERANCES[u] for u in _ids],
        benchmark:
            f"{RESULTS}/benchmarks/align_utterances/{_batch}.tsv"
        log:
            f"{RESULTS}/logs/align_utterances/{_batch}.log",
        script:
            "../scripts/align_utterances.py"

    for _character in CHARACTERS:

        rule:
            """A batch of utterances for one character: the weight trajectory (the mouth model), the
            animated mesh as USD with the audio (nonlinear blend + Poisson solve), and the
            weight exports."""
            name:
                f"animate_{_batch}__{batch_name(_character)}"
            input:
                alignments=align_manifest(_batch),
                model=model_path(_character, MODEL_KIND),
                sculpts=sculpts_manifest(_character),
                rig=_rig_inputs(_character),
            output:
                **_animate_outputs(_character, _batch, _ids),
            params:
                code=code_hash("animate"),
                ids=_ids,
                character=CHARACTERS[_character] if _rig_inputs(_character) else None,
                texts=[UTTERANCES[u].text or UTTERANCES[u].transcript or "" for u in _ids],
                line_kinds=[UTTERANCES[u].kind for u in _ids],
                tts_audio=TTS_AUDIO,
                synthesis=settings("synthesis"),
                export=settings("export"),
            resources:
                # per-batch rules have per-batch names, so the cluster profile cannot name them
                mem_mb=4000,
            benchmark:
                f"{RESULTS}/benchmarks/animate/{_character}/{_batch}.tsv"
            log:
                f"{RESULTS}/logs/animate/{_character}/{_batch}.log",
            script:
                "../scripts/animate.py"

        if config["preview"]["enabled"]:

            rule:
                """A batch of utterances for one character: MP4 previews of the character
                rendered headless, with sound."""
                name:
                    f"preview_{_batch}__{batch_name(_character)}"
                input:
                    animation=animate_manifest(_character, _batch),
                    alignments=align_manifest(_batch),
                    sculpts=sculpts_manifest(_character),
                    videos=list(_reference_videos(_ids).values()),
                output:
                    manifest=preview_manifest(_character, _batch),
                    previews=[preview_path(_character, u) for u in _ids],
                params:
                    code=code_hash("preview"),
                    ids=_ids,
                    videos=_reference_videos(_ids),
                    preview=settings("preview"),
                resources:
                    mem_mb=3000,
                benchmark:
                    f"{RESULTS}/benchmarks/preview/{_character}/{_batch}.tsv"
                log:
                    f"{RESULTS}/logs/preview/{_character}/{_batch}.log",
                script:
                    "../scripts/preview.py"
