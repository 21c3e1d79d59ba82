"""The run report: one self-contained HTML page with pictures, metrics and links.

:func:`build_report` writes a single ``.html`` file from a :class:`ReportInputs` (or a
plain dict of its fields). Every section is optional; the workflow passes what the run made.

Page layout, in order (a section is left out when its input is empty):

1. *Run*: a key/value table (``summary``: config hash, data, dates, …).
2. *Utterances*: one row per utterance: id, character, text, links to the USD file and the
   preview MP4 (an HTML5 ``<video controls preload="none">`` with a link beside it), the 3D
   player of the line's ``.glb`` (below), and any further files (``links``: weights CSV, ARKit
   CSV, …).
3. *Key-shapes*: the contact sheet and the key-shape metrics.
4. *Characters*: the sculpt sheet of each character and the cross-mapping metrics.
5. *Mouth models*: per character, every model and baseline on the held-out clips (the
   evaluate rule's JSON; the model that animates marked), the workflow's own output for
   held-out lines, the mouth opening of one held-out clip as tracked and as every method
   predicts it, and per model its predicted weights, cross-validation curves, parameters and
   learned values (pictures from :mod:`lipsync.report_models`); then the seed model's
   per-phoneme plot.
6. *Weight trajectories*: one plot per given trajectory (made here, see
   :func:`plot_trajectory`), phones shaded and labelled along the time axis.
8. *Benchmarks*: one table per ``results/bench/*.json`` file, nested keys flattened to
   dotted names (``usdc_point_cache.write_s``); ``machine`` and ``note`` as a caption.

Self-contained: pictures are embedded as ``data:image/png;base64`` URIs and the CSS is
inline, so the page needs no network and survives being mailed around. The USD and MP4
files are too big to embed; they are linked by paths relative to the report's folder, so the
``results`` folder can be moved as a whole. All text is HTML-escaped. Numbers are shown with
4 significant digits; NaN and None as ``n/a``. The file is written atomically.

3D player (with ``player_script``, :mod:`lipsync.player`): the bundle is copied beside the
page (``report_files/player.js``), and each utterance with a ``gltf`` file whose script twin
exists gets a ``<div class="player" id="3d-<character>-<id>">`` with a button. Nothing of
three.js is loaded until the first click (so the page loads as fast with the players as
without); a click loads the bundle, then the line's ``.glb``, and plays it in a canvas with
orbit controls, its morph animation following the clock of an ``<audio controls>`` element
(the sound named in the ``.glb``'s ``extras.audio``). The page address
``report.html#play=<player id>&t=<seconds>`` opens that player at that time. The player sets
``data-state`` (``loading``, ``ready``, ``error``) and ``data-time`` on its ``div``.
"""

import base64
import html
import io
import json
import math
import os
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from lipsync.atomic import write_text
from lipsync.errors import InputError

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

CSS = """
:root { --fg:#1d2430; --muted:#5b6675; --line:#d8dde4; --band:#f3f5f8; --accent:#2456a6; }
* { box-sizing: border-box; }
body { font: 15px/1.45 system-ui, -apple-system, "Segoe UI", Roboto, "DejaVu Sans", sans-serif;
       color: var(--fg); margin: 0; background: #fff; }
header { background: #1f2f4a; color: #fff; padding: 18px 32px; }
header h1 { margin: 0; font-size: 24px; font-weight: 600; }
header p { margin: 4px 0 0; color: #c9d3e3; font-size: 13px; }
nav { padding: 8px 32px; border-bottom: 1px solid var(--line); background: var(--band); font-size: 14px; }
nav a { margin-right: 16px; color: var(--accent); text-decoration: none; }
main { padding: 8px 32px 48px; max-width: 1400px; }
section { margin-top: 28px; }
h2 { font-size: 19px; border-bottom: 2px solid var(--line); padding-bottom: 4px; margin: 0 0 12px; }
h3 { font-size: 15px; margin: 18px 0 6px; color: var(--muted); }
figure { margin: 8px 0 16px; }
figure img { max-width: 100%; height: auto; border: 1px solid var(--line); background: #fff; }
figcaption { color: var(--muted); font-size: 13px; margin-top: 2px; }
table { border-collapse: collapse; margin: 6px 0 14px; font-size: 13.5px; }
th, td { border: 1px solid var(--line); padding: 4px 9px; text-align: left; vertical-align: top; }
th { background: var(--band); font-weight: 600; }
td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
tbody tr:nth-child(even) td { background: #fafbfc; }
table.kv td.num { text-align: left; }
table.kv td { max-width: 420px; overflow-wrap: anywhere; }
p.meta { color: var(--muted); font-size: 13px; margin: 0 0 4px; }
video { width: 240px; display: block; background: #000; }
.player button { font: inherit; padding: 3px 10px; cursor: pointer; }
.player canvas { display: block; border: 1px solid var(--line); cursor: grab; }
.player audio { width: 320px; display: block; margin-top: 4px; }
.player-status { color: var(--muted); font-size: 12px; font-variant-numeric: tabular-nums; }
.missing { color: #a33; font-style: italic; }
.grid { display: flex; flex-wrap: wrap; gap: 0 24px; align-items: flex-start; }
.grid > div { min-width: 280px; max-width: 580px; }
.grid p.meta { max-width: 560px; }
"""


@dataclass
class Trajectory:
    """One utterance's weight trajectory to plot.

    Parameters
    ----------
    id : str
        Utterance id (the plot's title).
    weights : (T, K) array_like of float
        Weight of each key-shape at frame t (time t / fps).
    fps : float
    phones : sequence of (start_s, end_s, label), or an object with ``.phones``, optional
        Shaded and labelled along the time axis.
    names : sequence of str, (K,), optional
        Key-shape names for the legend (default ``k0``, ``k1``, …).
    """

    id: str
    weights: object
    fps: float
    phones: object = None
    names: object = None


@dataclass
class ReportInputs:
    """Everything the report can show; each field optional.

    Parameters
    ----------
    title : str
    summary : dict
        Shown as the *Run* table (values: str or numbers; nested dicts flattened).
    contact_sheet : path
        Key-shape contact sheet PNG.
    keyshape_metrics : dict
        E.g. the key-shape JSON (number of key-shapes, fit residuals …); flattened.
    sculpt_sheets : dict of character name -> path
        Sculpt sheet PNG per character.
    crossmap_metrics : dict
        Cross-mapping metrics; a dict of character -> dict shows one table per character.
    phoneme_plot : path
        Per-phoneme model PNG.
    models : dict
        Character -> the evaluate rule's JSON (:func:`lipsync.evaluation.evaluate`).
    model_lines : dict
        Character -> the evaluate_lines rule's JSON, where the run has held-out lines.
    chosen_model : str
        The model kind that animates the lines.
    trajectories : list of Trajectory (or dicts of its fields)
    bench : list of path, or dict of name -> dict
        Benchmark JSON files (``results/bench/*.json``) or their loaded contents.
    utterances : list of dict
        Keys ``id`` (required), ``character``, ``text``, ``usd`` (path), ``preview`` (path
        to an MP4), ``gltf`` (path to the ``.glb``), ``links`` (dict of label -> path) and
        ``note`` (shown under the id, e.g. that the line is a training clip the models saw). A
        path that does not exist shows as *missing* rather than as a broken link.
    player_script : path, optional
        The 3D player's bundle (:data:`lipsync.player.BUNDLE`); copied beside the report, and
        each ``gltf`` gets a player. Without it the ``.glb`` files are only linked.
    """

    title: str = "lipsync run report"
    summary: dict = field(default_factory=dict)
    contact_sheet: object = None
    keyshape_metrics: dict = field(default_factory=dict)
    sculpt_sheets: dict = field(default_factory=dict)
    crossmap_metrics: dict = field(default_factory=dict)
    phoneme_plot: object = None
    models: dict = field(default_factory=dict)
    model_lines: dict = field(default_factory=dict)
    chosen_model: object = None
    trajectories: list = field(default_factory=list)
    bench: object = None
    utterances: list = field(default_factory=list)
    player_script: object = None


# --------------------------------------------------------------------------- formatting


def fmt_value(value, digits=4):
    """A cell's text: numbers to ``digits`` significant digits, NaN/None as ``n/a``."""
    if value is None:
        return "n/a"
    if isinstance(value, (bool, np.bool_)):
        return str(bool(value))
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        value = float(value)
        if not math.isfinite(value):
            return "n/a" if math.isnan(value) else str(value)
        return f"{value:.{digits}g}"
    if isinstance(value, (list, tuple)) and all(isinstance(v, (str, int, float, np.number)) for v in value):
        return ", ".join(fmt_value(v, digits) for v in value)
    return str(value)


def _is_number(value):
    return isinstance(value, (int, float, np.number)) and not isinstance(value, (bool, np.bool_))


def flatten(doc, prefix=""):
    """Nested dicts as one level with dotted keys: ``{"a": {"b": 1}}`` -> ``{"a.b": 1}``."""
    out = {}
    for key, value in doc.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict) and value:
            out.update(flatten(value, name + "."))
        else:
            out[name] = value
    return out


def _esc(text):
    return html.escape(str(text), quote=True)


def _cell(value, tag="td"):
    cls = ' class="num"' if _is_number(value) else ""
    return f"<{tag}{cls}>{_esc(fmt_value(value))}</{tag}>"


def html_table(rows, columns=None):
    """An escaped HTML ``<table>`` from a list of dicts (columns: first-seen key order)."""
    rows = list(rows)
    if columns is None:
        columns = []
        for row in rows:
            columns += [c for c in row if c not in columns]
    head = "".join(f"<th>{_esc(c)}</th>" for c in columns)
    body = "".join("<tr>" + "".join(_cell(row.get(c)) for c in columns) + "</tr>\n" for row in rows)
    return f"<table><thead><tr>{head}</tr></thead>\n<tbody>\n{body}</tbody></table>\n"


def kv_table(doc):
    """A two-column key/value table of a (flattened) dict."""
    rows = flatten(doc)
    body = "".join(f"<tr><th>{_esc(k)}</th>{_cell(v)}</tr>\n" for k, v in rows.items())
    return f'<table class="kv"><tbody>\n{body}</tbody></table>\n'


def _dataframe_rows(table):
    """Rows (list of dict) of a DataFrame or a list of dicts."""
    if hasattr(table, "to_dict") and hasattr(table, "columns"):
        df = table
        if any(n is not None for n in df.index.names):
            df = df.reset_index()
        return [dict(zip((str(c) for c in df.columns), row)) for row in df.itertuples(index=False)]
    return [dict(r) for r in table]


# --------------------------------------------------------------------------- pictures


def png_data_uri(source, what="picture"):
    """A ``data:image/png;base64,…`` URI of a PNG file (or of PNG bytes).

    Raises
    ------
    InputError
        The file is missing or is not a PNG.
    """
    if isinstance(source, (bytes, bytearray)):
        data, where = bytes(source), what
    else:
        where = source
        try:
            data = Path(source).read_bytes()
        except OSError as exc:
            raise InputError(f"cannot read the {what}: {exc.strerror}", where) from None
    if not data.startswith(PNG_MAGIC):
        raise InputError(f"the {what} is not a PNG file", where)
    return "data:image/png;base64," + base64.b64encode(data).decode("ascii")


def _figure(source, caption, what):
    alt = _esc(caption)
    return (f'<figure><img src="{png_data_uri(source, what)}" alt="{alt}">'
            f"<figcaption>{alt}</figcaption></figure>\n")


def plot_trajectory(weights, fps, phones=None, names=None, title=None, legend=8):
    """Plot a weight trajectory with the phones shaded along the time axis.

    Parameters
    ----------
    weights : (T, K) array_like of float
    fps : float
        Frame t is drawn at t / fps seconds.
    phones : sequence of (start_s, end_s, label), or an object with ``.phones``, optional
    names : sequence of str, (K,), optional
    title : str, optional
    legend : int
        Only the ``legend`` dimensions with the largest peak weight get a colour and a legend
        entry; the others are thin grey lines (20 coloured lines cannot be told apart).

    Returns
    -------
    bytes
        A PNG image.

    Raises
    ------
    InputError
        Weights not (T, K) or not finite, a name count other than K, fps not positive, or
        a malformed phone.
    """
    from matplotlib.figure import Figure

    where = title or "trajectory"
    try:
        fps = float(fps)
    except (TypeError, ValueError):
        raise InputError(f"fps must be a number, got {fps!r}", where) from None
    W = np.asarray(weights, dtype=float)
    if W.ndim != 2 or W.shape[0] == 0 or W.shape[1] == 0:
        raise InputError(f"weights must be a (T, K) array, got shape {W.shape}", where)
    if not np.isfinite(W).all():
        raise InputError("weights hold a non-finite value", where)
    if not (np.isfinite(fps) and fps > 0):
        raise InputError(f"fps must be positive, got {fps}", where)
    K = W.shape[1]
    names = [f"k{k}" for k in range(K)] if names is None else [str(n) for n in names]
    if len(names) != K:
        raise InputError(f"{len(names)} names for {K} weight columns", where)
    t = np.arange(len(W)) / float(fps)

    fig = Figure(figsize=(11, 3.4), dpi=100)
    ax = fig.add_subplot()
    if phones is not None:
        from lipsync.synthesis import phone_intervals

        bounds, labels = phone_intervals(phones, where)
        for i, label in enumerate(labels):
            lo, hi = bounds[i], bounds[i + 1]
            ax.axvspan(lo, hi, color="#e8edf4" if i % 2 else "#f7f9fb", zorder=0, lw=0)
            ax.axvline(lo, color="#c5ceda", lw=0.6, zorder=0.5)
            ax.text((lo + hi) / 2, 1.0, label, transform=ax.get_xaxis_transform(), ha="center",
                    va="bottom", fontsize=7, color="#334", clip_on=False)
    top = set(np.argsort(-W.max(axis=0), kind="stable")[:legend])
    colours = iter(["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b",
                    "#e377c2", "#17becf", "#bcbd22", "#7f7f7f"] * (1 + legend // 10))
    for k in range(K):
        if k in top:
            ax.plot(t, W[:, k], lw=1.6, color=next(colours), label=names[k], zorder=3)
        else:
            ax.plot(t, W[:, k], lw=0.7, color="#9aa3ad", alpha=0.8, zorder=2)
    ax.set_xlim(0, max(t[-1], bounds[-1] if phones is not None else 0) or 1.0 / fps)
    ax.set_ylim(min(0.0, W.min()) - 0.02, max(1.0, W.max()) + 0.02)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("weight")
    if title:
        ax.set_title(title, pad=14, fontsize=10)
    ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8, frameon=False)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


# --------------------------------------------------------------------------- sections


def _link(path, report_dir, label=None):
    """A relative link to ``path``, or a *missing* marker if the file does not exist."""
    p = Path(path)
    if not p.is_file():
        return f'<span class="missing">{_esc(label or p.name)} missing</span>'
    return f'<a href="{_esc(_href(p, report_dir))}">{_esc(label or p.name)}</a>'


def _video(path, report_dir):
    p = Path(path)
    if not p.is_file():
        return f'<span class="missing">{_esc(p.name)} missing</span>'
    return (f'<video controls preload="none" src="{_esc(_href(p, report_dir))}"></video>'
            + _link(p, report_dir))


def _href(path, report_dir):
    """``path`` relative to the report's folder, /-separated and URL-quoted."""
    from urllib.parse import quote

    return quote("/".join(os.path.relpath(Path(path).resolve(), report_dir.resolve()).split(os.sep)))


def _player(u, report_dir, with_player):
    """The 3D cell: a player of the line's .glb (when its script twin exists) and a link to it."""
    from lipsync.player import twin_path

    glb = Path(u["gltf"])
    twin = twin_path(glb)
    if not (with_player and glb.is_file() and twin.is_file()):
        return _link(glb, report_dir)
    ident = "3d-" + "-".join(str(x) for x in (u.get("character"), u["id"]) if x).replace(" ", "_")
    return (f'<div class="player" id="{_esc(ident)}" data-glb="{_esc(_href(glb, report_dir))}" '
            f'data-script="{_esc(_href(twin, report_dir))}"><button type="button">&#9654; 3D</button></div>'
            + _link(glb, report_dir))


# Loads the player's bundle on the first click (or for a #play=<id>&t=<s> address), then opens
# the player (lipsync.player, player/player.js). Classic script: a page opened from disk may not
# load ES modules.
PAGE_SCRIPT = """
(function () {
  var loading = null;
  function bundle() {
    if (!loading) loading = new Promise(function (resolve, reject) {
      var s = document.createElement("script");
      s.src = "%s";
      s.onload = resolve;
      s.onerror = function () { reject(new Error("cannot load " + s.src)); };
      document.head.appendChild(s);
    });
    return loading;
  }
  function open(el, t) {
    el.dataset.state = "loading";
    return bundle().then(function () { return window.lipsyncPlayer.open(el, t || 0); }).catch(function (e) {
      el.dataset.state = "error";
      el.textContent = "3D player: " + e.message;
      console.error(e);
    });
  }
  document.addEventListener("click", function (e) {
    var b = e.target.closest && e.target.closest(".player button");
    if (b) open(b.closest(".player"));
  });
  var m = /(?:^#|&)play=([^&]+)(?:&t=([0-9.]+))?/.exec(location.hash);
  var el = m && document.getElementById(decodeURIComponent(m[1]));
  if (el) { el.scrollIntoView({ block: "nearest" }); open(el, parseFloat(m[2] || "0")); }
})();
"""


def _utterance_section(utterances, report_dir, with_player=False):
    link_labels = []
    for u in utterances:
        if "id" not in u:
            raise InputError("an utterance entry has no 'id'", "report utterances")
        link_labels += [k for k in (u.get("links") or {}) if k not in link_labels]
    has_text = any(u.get("text") for u in utterances)
    has_gltf = any(u.get("gltf") for u in utterances)
    head = (["utterance", "character"] + (["text"] if has_text else []) + ["USD", "preview"]
            + (["3D"] if has_gltf else []) + link_labels)
    rows = []
    for u in utterances:
        cells = [_esc(u["id"]) + (f'<p class="meta">{_esc(u["note"])}</p>' if u.get("note") else ""),
                 _esc(u.get("character", ""))]
        if has_text:
            cells.append(_esc(u.get("text") or ""))
        cells.append(_link(u["usd"], report_dir) if u.get("usd") else "")
        cells.append(_video(u["preview"], report_dir) if u.get("preview") else "")
        if has_gltf:
            cells.append(_player(u, report_dir, with_player) if u.get("gltf") else "")
        links = u.get("links") or {}
        cells += [_link(links[k], report_dir) if k in links else "" for k in link_labels]
        rows.append("<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>\n")
    thead = "".join(f"<th>{_esc(h)}</th>" for h in head)
    return f"<table><thead><tr>{thead}</tr></thead>\n<tbody>\n{''.join(rows)}</tbody></table>\n"


def _models_section(evaluations, lines, chosen):
    """Per character: the held-out tables, the opening plot, each model's plots and values."""
    from lipsync.report_models import plot_cv, plot_openings

    parts = []
    for character, doc in evaluations.items():
        held = doc.get("held_out_clips", [])
        parts.append(f"<h3>{_esc(character)}</h3>\n<p class=\"meta\">{len(held)} held-out clips, never seen by "
                     f"the models: {_esc(', '.join(held))}</p>\n")
        parts.append(html_table([{"method": m + (" (animates)" if m == chosen else ""), **v}
                                 for m, v in doc["methods"].items()]))
        if character in lines:
            parts.append('<p class="meta">The lines the workflow animated for held-out clips (their own alignment, '
                         "the model that animates, the trajectory files) against the clips' video:</p>\n")
            parts.append(html_table([{"method": m, **v} for m, v in lines[character]["methods"].items()]))
        example = doc.get("example") or {}
        if example.get("opening"):
            parts.append(_figure(plot_openings(example, f"{character}: held-out clip {example['clip']}"),
                                 f"Mouth opening of held-out clip {example['clip']}: tracked and predicted",
                                 "opening plot"))
        cells = []
        for kind, description in doc.get("models", {}).items():
            cell = f"<h3>{_esc(kind)}{' (animates the lines)' if kind == chosen else ''}</h3>\n"
            if kind in example.get("weights", {}):
                times = np.asarray(example["times"], dtype=float)
                fps = 1.0 / float(np.median(np.diff(times))) if len(times) > 1 else 25.0
                png = plot_trajectory(np.asarray(example["weights"][kind], dtype=float), fps, example["phones"],
                                      title=f"{kind}: {example['clip']}")
                cell += _figure(png, f"{kind}: predicted key-shape weights of {example['clip']}", "trajectory plot")
            cv = plot_cv(description)
            if cv is not None:
                what = ("validation curve on training clips held out of training (red: the kept parameters)"
                        if kind == "sequence" else "cross-validation over training clips (red: chosen)")
                cell += _figure(cv, f"{kind}: {what}", "CV plot")
            params = {k: v for k, v in description["params"].items() if not k.endswith("_grid")}
            cell += kv_table({"learned": description["learned"], "params": params})
            cells.append(f"<div>{cell}</div>")
        parts.append(f'<div class="grid">{"".join(cells)}</div>\n')
    return "".join(parts)


def _load_bench(bench):
    """(name, flattened dict) per benchmark, from paths or a name -> dict mapping."""
    if isinstance(bench, dict):
        items = list(bench.items())
    else:
        items = []
        for p in bench:
            try:
                doc = json.loads(Path(p).read_text(encoding="utf-8"))
            except OSError as exc:
                raise InputError(f"cannot read the benchmark: {exc.strerror}", p) from None
            except json.JSONDecodeError as exc:
                raise InputError(f"benchmark file is not JSON ({exc})", p) from None
            if not isinstance(doc, dict):
                raise InputError("benchmark file does not hold a JSON object", p)
            items.append((doc.get("benchmark", Path(p).stem), doc))
    return [(str(name), doc) for name, doc in items]


def _bench_section(bench):
    out = ""
    for name, doc in _load_bench(bench):
        doc = dict(doc)
        doc.pop("benchmark", None)
        meta = []
        if isinstance(doc.get("machine"), dict):
            m = doc.pop("machine")
            meta.append(", ".join(f"{k} {fmt_value(v)}" for k, v in m.items()))
        if isinstance(doc.get("note"), str):
            meta.append(doc.pop("note"))
        caption = "".join(f'<p class="meta">{_esc(line)}</p>' for line in meta)
        out += f"<div><h3>{_esc(name)}</h3>\n{caption}\n{kv_table(doc)}</div>\n"
    return f'<div class="grid">\n{out}</div>\n'



def _as_inputs(inputs, overrides):
    if inputs is None:
        inputs = {}
    if isinstance(inputs, ReportInputs):
        inputs = {f.name: getattr(inputs, f.name) for f in fields(ReportInputs)}
    merged = {**dict(inputs), **overrides}
    known = {f.name for f in fields(ReportInputs)}
    unknown = sorted(set(merged) - known)
    if unknown:
        raise InputError(f"unknown report inputs {unknown}; known: {sorted(known)}", "report")
    return ReportInputs(**{k: v for k, v in merged.items() if v is not None})


def render_report(inputs, report_dir="."):
    """The report page as a string (see :func:`build_report`); links relative to ``report_dir``."""
    r = _as_inputs(inputs, {})
    report_dir = Path(report_dir)
    sections = []

    def add(anchor, heading, body):
        if body:
            sections.append((anchor, heading, f'<section id="{anchor}"><h2>{_esc(heading)}</h2>\n{body}</section>\n'))

    add("run", "Run", kv_table(r.summary) if r.summary else "")
    with_player = r.player_script is not None
    add("utterances", "Utterances",
        _utterance_section(r.utterances, report_dir, with_player) if r.utterances else "")

    body = ""
    if r.contact_sheet is not None:
        body += _figure(r.contact_sheet, "Key-shape contact sheet", "contact sheet")
    if r.keyshape_metrics:
        body += "<h3>Key-shape metrics</h3>\n" + kv_table(r.keyshape_metrics)
    add("keyshapes", "Key-shapes", body)

    body = ""
    if r.sculpt_sheets:
        body += '<div class="grid">' + "".join(
            f"<div>{_figure(p, f'Sculpt sheet: {name}', f'sculpt sheet of {name}')}</div>"
            for name, p in r.sculpt_sheets.items()) + "</div>\n"
    if r.crossmap_metrics:
        body += "<h3>Cross-mapping metrics</h3>\n"
        per_character = all(isinstance(v, dict) for v in r.crossmap_metrics.values())
        if per_character:
            body += "".join(f"<h3>{_esc(name)}</h3>\n{kv_table(m)}" for name, m in r.crossmap_metrics.items())
        else:
            body += kv_table(r.crossmap_metrics)
    add("characters", "Characters", body)

    body = _models_section(r.models, r.model_lines, r.chosen_model) if r.models else ""
    if r.phoneme_plot is not None:
        body += "<h3>The seed model's Gaussians</h3>\n" + _figure(r.phoneme_plot, "Per-phoneme mean weights (ezzat)",
                                                                 "phoneme model plot")
    add("models", "Mouth models", body)

    body = ""
    for tr in r.trajectories:
        tr = tr if isinstance(tr, Trajectory) else Trajectory(**tr)
        png = plot_trajectory(tr.weights, tr.fps, tr.phones, tr.names, title=str(tr.id))
        body += _figure(png, f"Weight trajectory: {tr.id}", f"trajectory plot of {tr.id}")
    add("trajectories", "Weight trajectories", body)

    if r.bench:
        add("bench", "Benchmarks", _bench_section(r.bench))

    nav = "".join(f'<a href="#{a}">{_esc(h)}</a>' for a, h, _ in sections)
    body = "".join(s for _, _, s in sections)
    script = ""
    if with_player and 'class="player"' in body:
        from lipsync.player import PLAYER_SCRIPT

        script = f"<script>{PAGE_SCRIPT % PLAYER_SCRIPT}</script>\n"
    return ("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
            f"<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n"
            f"<title>{_esc(r.title)}</title>\n<style>{CSS}</style>\n</head>\n<body>\n"
            f"<header><h1>{_esc(r.title)}</h1><p>lipsync run report</p></header>\n"
            f"<nav>{nav}</nav>\n<main>\n{body}</main>\n{script}</body>\n</html>\n")


def build_report(path, inputs=None, /, **fields_):
    """Write the run report as one self-contained HTML page, atomically.

    Parameters
    ----------
    path : str or os.PathLike
        The ``.html`` file; links to USD and preview files are relative to its folder.
    inputs : ReportInputs or dict, optional
        The report's content (fields of :class:`ReportInputs`).
    **fields_
        Fields of :class:`ReportInputs` given directly (override ``inputs``), e.g.
        ``build_report(path, title="run 3", contact_sheet="results/keyshapes/sheet.png")``.

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    InputError
        An unknown input field, a picture that is missing or not a PNG, a benchmark file that
        is not JSON, an utterance without ``id``, a trajectory that cannot be plotted, or a
        ``player_script`` that does not exist. Nothing is written then.
    """
    path = Path(path)
    r = _as_inputs(inputs, fields_)
    page = render_report(r, report_dir=path.parent)
    if r.player_script is not None:
        from lipsync.player import install_player

        install_player(r.player_script, path.parent)
    write_text(path, page)
    return path
