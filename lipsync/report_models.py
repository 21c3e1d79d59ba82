"""Pictures of the report's *Mouth models* section (:mod:`lipsync.report` lays it out).

From the evaluate rule's JSON (:func:`lipsync.evaluation.evaluate`): the mouth opening over
time of one held-out clip, tracked and as every method predicts it (:func:`plot_openings`),
and a model's cross-validation curves (:func:`plot_cv`). Both return PNG bytes.
"""

import io

import numpy as np

_RMSE = "CV weight RMSE"

# colours of the methods in the opening plot; models first, baselines dashed
_STYLE = {"tracked": ("#000000", "-", 2.2), "sequence": ("#ff7f0e", "-", 1.9), "context": ("#d62728", "-", 1.8),
          "ezzat": ("#1f77b4", "-", 1.6),
          "linear": ("#2ca02c", "--", 1.1), "step": ("#9467bd", ":", 1.1)}


def _png(fig):
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def plot_openings(example, title):
    """PNG: the example clip's inner-lip opening, tracked and per method (``closed`` and ``measured`` left out)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 3.2), dpi=100)
    ax = fig.add_subplot()
    t = np.asarray(example["times"], dtype=float)
    for start, end, label in example["phones"]:
        ax.axvline(start, color="#d5dbe3", lw=0.6, zorder=0)
        ax.text((start + end) / 2, 1.0, label, transform=ax.get_xaxis_transform(), ha="center", va="bottom",
                fontsize=7, color="#334", clip_on=False)
    for method, curve in example["opening"].items():
        if method in ("closed", "measured"):
            continue
        colour, dash, width = _STYLE.get(method, ("#7f7f7f", "-.", 1.2))
        y = np.array([np.nan if v is None else v for v in curve], dtype=float)
        ax.plot(t, 10.0 * y, dash, color=colour, lw=width, label=method)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("inner-lip opening (mm)")
    ax.set_title(title, pad=14, fontsize=10)
    ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8, frameon=False)
    fig.tight_layout()
    return _png(fig)


def plot_cv(description):
    """PNG of a model's cross-validation curves (error against each searched value), or None.

    The ridge and Eq. 2 models show the cross-validated weight RMSE against each searched
    hyperparameter; the sequence model its validation loss against the training epoch.
    """
    from matplotlib.figure import Figure

    cv = description.get("cv_results") or {}
    # (x label, x, y, log x, title, y label, index of the chosen point or None for the lowest)
    curves = []
    if description["kind"] == "ezzat" and cv.get("rmse"):
        rmse = np.array(cv["rmse"], dtype=float)  # offsets × λ
        o = int(np.nanargmin(np.nanmin(rmse, axis=1)))
        l_ = int(np.nanargmin(rmse[o]))
        curves.append(("λ", cv["lam"], rmse[o], True, f"at offset {cv['offset'][o]:+.3f} s", _RMSE, None))
        if len(cv["offset"]) > 1:
            curves.append(("offset (s)", cv["offset"], rmse[:, l_], False, f"at λ {cv['lam'][l_]:.3g}", _RMSE, None))
    if description["kind"] == "context":
        if "alpha" in cv:
            a = cv["alpha"]
            rmse = np.array(a["rmse"], dtype=float)  # smoothing × α
            s = int(np.nanargmin(np.nanmin(rmse, axis=1)))
            curves.append(("ridge α", a["alpha"], rmse[s], True, f"smoothing {a['smoothing'][s]:g} s", _RMSE, None))
            if a.get("phone_rmse") is not None:
                curves.append(("ridge α (phones only)", a["alpha"], np.array(a["phone_rmse"], dtype=float)[s], True,
                               "the fit for lines without audio", _RMSE, None))
        if "offset" in cv:
            o = cv["offset"]
            rmse = np.array(o["rmse"], dtype=float)  # offset × smoothing
            s = int(np.nanargmin(np.nanmin(rmse, axis=0)))
            curves.append(("offset (s)", o["offset"], rmse[:, s], False, f"at α {o['alpha']:.3g}", _RMSE, None))
    if description["kind"] == "sequence" and cv.get("epoch"):
        unit = "validation lip error (mm²)" if cv.get("loss") == "lip mm2" else "validation weight error"
        # the final parameters are kept: the last point is the chosen one
        curves.append(("training epoch", cv["epoch"], np.array(cv["validation_loss"], dtype=float), False,
                       "validation clips", unit, -1))
        if cv.get("phone_validation_loss") is not None:
            curves.append(("training epoch", cv["epoch"], np.array(cv["phone_validation_loss"], dtype=float), False,
                           "phones only (lines without audio)", unit, -1))
    if not curves:
        return None
    fig = Figure(figsize=(3.6 * len(curves), 2.8), dpi=100)
    for i, (name, x, y, log, note, unit, best) in enumerate(curves):
        ax = fig.add_subplot(1, len(curves), i + 1)
        ax.plot(x, y, "o-", color="#2456a6", ms=3)
        best = int(np.nanargmin(y)) if best is None else best
        ax.plot([x[best]], [y[best]], "o", color="#d62728", ms=6)
        if log:
            ax.set_xscale("log")
        ax.set_xlabel(name)
        ax.set_ylabel(unit)
        ax.set_title(note, fontsize=8)
    what = ("validation loss while training, on training clips held out of it" if description["kind"] == "sequence"
            else "cross-validation over training clips")
    fig.suptitle(f"{description['kind']}: {what}", fontsize=10)
    fig.tight_layout()
    return _png(fig)
