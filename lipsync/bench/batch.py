"""Workflow batch benchmark: many utterances through the Snakemake workflow.

``python -m lipsync.bench batch [--utterances 1000] [--dag 10000] [--batch-size N] [--keep DIR]``

1. Writes an utterance sheet of ``--utterances`` lines: half GRID s1 clips (audio +
   transcript, forced alignment; each of the 200 clips several times under new ids), half
   GRID sentences as text alone (speech made by espeak-ng).
2. Runs the workflow's training targets for the default character on the default
   (demo) training set: the mouth model that animates (``model.kind``). It comes from the
   between-workflow cache when the default run has been made before; the time is reported.
3. Times the batch run itself, "after the model exists": alignment, the mouth model's
   trajectory, USD export and weight exports of every utterance (previews off), on all
   cores. Reports the wall time, utterances per second and the number of jobs.
4. Times DAG building (``snakemake -n``) for a sheet of ``--dag`` text lines, previews on.

The work folder is temporary unless ``--keep DIR`` is given. Needs the GRID s1 folder
(``--data``, default the shared data folder or ``$LIPSYNC_DATA/grid_s1``).
"""

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from lipsync.bench import data_dir

REPO = Path(__file__).resolve().parents[2]
CHARACTER = "performer"


def _snakemake(work, *args, config, cores):
    cmd = [
        str(Path(sys.executable).with_name("snakemake")), "--snakefile", str(REPO / "Snakefile"),
        "--directory", str(work), "--profile", str(REPO / "profiles" / "default"), "--cores", str(cores),
        *args, "--configfile", str(config),
    ]
    start = time.perf_counter()
    proc = subprocess.run(cmd, cwd=work, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    seconds = time.perf_counter() - start
    if proc.returncode != 0:
        raise RuntimeError(f"snakemake failed ({proc.returncode}):\n{proc.stdout[-4000:]}")
    return seconds, proc.stdout


def _jobs(output):
    match = re.search(r"^total\s+(\d+)\s*$", output, flags=re.M)
    return int(match.group(1)) if match else 0


def write_sheet(path, n, grid_dir):
    """An utterance sheet of ``n`` lines: GRID audio + transcript, and GRID sentences as text."""
    from lipsync.alignment import grid_transcript

    videos = sorted(Path(grid_dir, "video").glob("*.mpg"))
    if not videos:
        raise FileNotFoundError(f"no GRID videos in {grid_dir}/video")
    sentences = [(v, grid_transcript(Path(grid_dir, "align", f"{v.stem}.align"))) for v in videos]
    lines = ["id\taudio\ttranscript\ttext"]
    for k in range(n):
        video, sentence = sentences[k % len(sentences)]
        if k % 2 == 0:
            lines.append(f"grid_{k:05d}_{video.stem}\t{video}\t{sentence}\t")
        else:
            lines.append(f"text_{k:05d}\t\t\t{sentence.capitalize()}")
    Path(path).write_text("\n".join(lines) + "\n")


def _default_batch_size():
    import yaml

    schema = yaml.safe_load((REPO / "workflow" / "schemas" / "config.schema.yaml").read_text())
    return schema["properties"]["utterances"]["properties"]["batch_size"]["default"]


def _default_model_kind():
    import yaml

    schema = yaml.safe_load((REPO / "workflow" / "schemas" / "config.schema.yaml").read_text())
    return schema["properties"]["model"]["properties"]["kind"]["default"]


def _config(path, sheet, preview, batch_size):
    text = f"utterances: {{sheet: '{sheet}'" + (f", batch_size: {batch_size}" if batch_size else "") + "}\n"
    text += f"preview: {{enabled: {'true' if preview else 'false'}}}\n"
    Path(path).write_text(text)


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m lipsync.bench batch", description=__doc__.split("\n")[0])
    parser.add_argument("--utterances", type=int, default=1000)
    parser.add_argument("--dag", type=int, default=10000, help="sheet size for the DAG-building time (0 = skip)")
    parser.add_argument("--batch-size", type=int, default=None, help="utterances.batch_size (default: config's)")
    parser.add_argument("--cores", type=int, default=os.cpu_count())
    parser.add_argument("--data", type=Path, default=data_dir("grid_s1"))
    parser.add_argument("--keep", type=Path, default=None, help="work folder to keep (default: temporary)")
    args = parser.parse_args(argv)

    with tempfile.TemporaryDirectory(prefix="lipsync-batch-") as tmp:
        work = (args.keep or Path(tmp)).resolve()
        work.mkdir(parents=True, exist_ok=True)
        sheet, config = work / "utterances.tsv", work / "config.yaml"
        write_sheet(sheet, args.utterances, args.data)
        _config(config, sheet, preview=False, batch_size=args.batch_size)
        kind = _default_model_kind()
        train_s, _ = _snakemake(work, f"results/model/{CHARACTER}/{kind}.npz", config=config, cores=args.cores)

        from lipsync.sheets import read_utterance_sheet

        ids = [u.id for u in read_utterance_sheet(sheet)]
        targets = [f"results/usd/{CHARACTER}/{u}.usdc" for u in ids]
        targets += [f"results/weights_export/{CHARACTER}/{u}.csv" for u in ids]
        load_before = os.getloadavg()
        batch_s, out = _snakemake(work, *targets, config=config, cores=args.cores)
        result = {
            "utterances": len(ids),
            "kinds": {"audio+transcript": sum(u.startswith("grid_") for u in ids),
                      "text (espeak-ng)": sum(u.startswith("text_") for u in ids)},
            "cores": args.cores,
            "batch_size": args.batch_size or "config default",
            "training_targets_s": train_s,
            "batch_wall_s": batch_s,
            "utterances_per_s": len(ids) / batch_s,
            "jobs": _jobs(out),
            "model": kind,
            "steps": "alignment (or TTS), mouth model, USD export (.usdc, blendshapes), glTF, weight CSV/JSON",
            "goal_utterances_per_s": 5.0,
            "load_average_before": load_before,
            "usd_bytes_total": sum(p.stat().st_size for p in (work / "results" / "usd" / CHARACTER).glob("*.usdc")),
        }
        if args.dag:
            dag_sheet, dag_config = work / "dag_utterances.tsv", work / "dag_config.yaml"
            rows = ["id\ttext"] + [f"line_{k:05d}\tBin blue at f two now number {k}" for k in range(args.dag)]
            dag_sheet.write_text("\n".join(rows) + "\n")
            _config(dag_config, dag_sheet, preview=True, batch_size=args.batch_size)
            times = []
            for _ in range(3):
                seconds, _ = _snakemake(work, "-n", "-q", config=dag_config, cores=args.cores)
                times.append(seconds)
            from lipsync.batches import batch_items

            batches = batch_items([f"line_{k:05d}" for k in range(args.dag)], args.batch_size or _default_batch_size())
            result["dag"] = {"utterances": args.dag, "batches": len(batches), "wall_s_median_of_3": sorted(times)[1],
                             "wall_s": times, "goal_s": 30.0,
                             "note": "snakemake -n -q on the whole workflow (previews on), interpreter start included"}
    return result
