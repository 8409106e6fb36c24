"""`wvn report`: one self-contained HTML page of a run's (or a study's) folder, `report.html`.

Self-contained: every picture is inline (base64 PNG), the style sheet too, and the page
has no script and fetches nothing, so it opens anywhere, offline, and can be mailed.
A run's page: the summary table, the learning curves, the overlays over time, the
scores against labels (in-run and, with `heldout`, those of a `wvn predict --labels`
folder) and the config. A study's: its table per config, the cells and the loss curves.
"""

from __future__ import annotations

import base64
import csv
import html
import io
import json
import re
from pathlib import Path

import yaml

from ..core.errors import CheckpointError
from ..core.files import METRICS, OVERLAYS
from .metrics import RunMetrics, read_metrics

REPORT = "report.html"
PREDICTIONS = "predictions.json"  # what `wvn predict` writes beside its pictures
STUDY_FILES = ("study.csv", "cells.csv")
_OVERLAY_NAME = re.compile(r"overlay_\d+_(?P<camera>.+)_(?P<t>\d+(\.\d+)?)s\.png$")

STYLE = """
body { font: 14px/1.45 system-ui, -apple-system, "Segoe UI", sans-serif; margin: 24px auto; max-width: 1180px;
       color: #1d1d1f; padding: 0 16px; }
h1 { font-size: 22px; margin-bottom: 2px; } h2 { font-size: 17px; margin-top: 28px; border-bottom: 1px solid #ddd; }
.sub { color: #666; margin-top: 0; }
table { border-collapse: collapse; margin: 8px 0; } td, th { padding: 3px 10px; border-bottom: 1px solid #eee;
        text-align: left; vertical-align: top; } th { background: #f5f5f7; font-weight: 600; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
img { max-width: 100%; } .strip { display: flex; flex-wrap: wrap; gap: 10px; }
figure { margin: 0; flex: 1 1 520px; } figcaption { color: #555; font-size: 12px; }
pre { background: #f5f5f7; padding: 10px; overflow-x: auto; font-size: 12px; }
.note { color: #666; }
"""


def write_report(folder: str | Path, heldout: str | Path | None = None) -> Path:
    """Write FOLDER/report.html for a run's folder (it holds metrics.json) or a study's (study.csv)."""
    folder = Path(folder)
    if (folder / METRICS).is_file():
        page = run_page(folder, read_metrics(folder / METRICS), heldout)
    elif all((folder / name).is_file() for name in STUDY_FILES):
        if heldout is not None:
            raise CheckpointError(f"--heldout is for a run's folder; '{folder}' is a study's")
        page = study_page(folder)
    else:
        raise CheckpointError(f"'{folder}' is neither a run's output folder (no {METRICS}) nor a study's (no "
                              f"{' and '.join(STUDY_FILES)}); give the --out of wvn run, wvn live or wvn study")
    path = folder / REPORT
    path.write_text(page, encoding="utf-8")
    return path


# --- a run ------------------------------------------------------------------------------------


def run_page(folder: Path, metrics: RunMetrics, heldout: str | Path | None) -> str:
    from .plots import learning_curves  # matplotlib, only here

    t0 = metrics.start()
    title = f"wvn {metrics.runtime}: {Path(metrics.source).name}"
    body = [f"<h1>{_e(title)}</h1>",
            f"<p class=sub>{_e(str(folder.resolve()))} &middot; written {_e(metrics.written_at or '?')} by "
            f"{_e(metrics.tool)} on {_e(metrics.host or '?')}</p>",
            "<h2>Summary</h2>", _table(summary_rows(metrics), header=False)]
    body += ["<h2>Learning curves</h2>",
             f"<p class=note>time since the {'recording' if metrics.runtime == 'replay' else 'source'}'s first "
             "stamp</p>", _figure(learning_curves(metrics), "learning curves")]
    overlays = sorted((folder / OVERLAYS).glob("*.png")) if (folder / OVERLAYS).is_dir() else []
    body.append("<h2>Overlays over time</h2>")
    if overlays:
        body.append("<p class=note>blue traversable, red untraversable (below the threshold); the confidence "
                    "and, with labels, the ground truth beside each</p><div class=strip>")
        for path in overlays:
            match = _OVERLAY_NAME.search(path.name)
            caption = f"{match['camera']}, {float(match['t']):.1f} s" if match else path.name
            body.append(f"<figure>{_png(path.read_bytes(), caption)}<figcaption>{_e(caption)}</figcaption></figure>")
        body.append("</div>")
    else:
        body.append("<p class=note>none written (runtime.overlays: 0, or the live runtime, which writes none)</p>")
    body += ["<h2>Against labels</h2>", scores_section(metrics, t0, heldout)]
    body += ["<h2>Config</h2>", f"<pre>{_e(yaml.safe_dump(metrics.config, sort_keys=False))}</pre>"]
    return _page(title, body)


def summary_rows(metrics: RunMetrics) -> list[tuple[str, str]]:
    f, m, tr, tp = metrics.frames, metrics.mission, metrics.training, metrics.throughput
    config = metrics.config
    rows = [("runtime", metrics.runtime), ("source", metrics.source),
            ("pipeline", ", ".join(f"{slot} {config.get(slot, {}).get('name', '?')}"
                                   for slot in ("backbone", "subsampler", "score", "inference"))),
            ("ended", "finished" if metrics.finished else
             f"interrupted ({metrics.stopped_by or 'stopped early'})" if metrics.interrupted else
             f"stopped: {metrics.stopped_by or metrics.error or '?'}")]
    if f is not None:
        rows.append(("frames", f"{f.seen} seen, {f.processed} processed, {f.inferred} inferred, "
                               f"{f.added_to_mission} mission nodes"))
    rows += [("mission graph", f"{m.nodes if m.nodes is not None else '?'} nodes, "
                               f"{m.valid_nodes if m.valid_nodes is not None else '?'} with labels"),
             ("training steps", str(tr.steps)), ("threshold at the end", f"{metrics.threshold:.3f}")]
    if tr.loss_total:
        last = tr.loss_total[-50:]
        rows.append(("loss, mean of the last steps", f"{sum(last) / len(last):.4g} ({len(last)} steps)"))
    if metrics.evaluation is not None:
        last10 = metrics.evaluation.last10
        rows.append(("AUROC (last 10 labelled frames)", f"{last10['auroc']:.3f}"))
        if last10.get("accuracy") is not None:
            rows.append(("accuracy at the threshold (last 10)", f"{last10['accuracy']:.3f}"))
    rows.append(("speed", f"{tp.frames_per_s:.2f} frames/s over {tp.wall_s:.1f} s" if tp.frames_per_s
                 else f"no frame processed ({tp.wall_s:.1f} s)"))
    timings = ", ".join(f"{k} {v.median:.1f}" for k, v in metrics.timings_ms.items())
    rows.append(("median ms per stage", timings or "-"))
    rows.append(("skipped", ", ".join(f"{n} {k}" for k, n in sorted(metrics.skipped.items())) or "nothing"))
    return rows


def scores_section(metrics: RunMetrics, t0: float, heldout: str | Path | None) -> str:
    parts = []
    ev = metrics.evaluation
    if ev is not None and ev.t:
        parts.append(f"<p>In the run: {len(ev.t)} labelled frames scored, one every runtime.eval_period s; AUROC "
                     f"of the last 10 {ev.last10['auroc']:.3f} (first {ev.auroc[0]:.3f} at "
                     f"{ev.t[0] - t0:.1f} s, best {max(ev.auroc):.3f}).</p>")
    if heldout is not None:
        path = Path(heldout) / PREDICTIONS
        try:
            result = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise CheckpointError(f"--heldout: '{path}' cannot be read ({getattr(exc, 'strerror', None) or exc}); "
                                  "expected the --out of `wvn predict --labels`") from None
        if result.get("auroc") is None:
            parts.append(f"<p>Held-out ({_e(str(heldout))}): predicted without --labels, so no score.</p>")
        else:
            parts.append("<p>Held-out views (<code>wvn predict --labels</code>):</p>" + _table([
                ("folder", str(Path(heldout).resolve())), ("images", str(result.get("images"))),
                ("AUROC over the labelled pixels", f"{result['auroc']:.3f}"),
                ("accuracy at the model's threshold", f"{result['accuracy']:.3f}"),
                ("threshold", f"{result['threshold']:.3f}"), ("labelled pixels", str(result.get("labelled_pixels")))],
                header=False))
    return "".join(parts) or ("<p class=note>no labels: the recording has none"
                              + (" (and the live runtime scores none)" if metrics.runtime == "live" else "")
                              + "; score a model on labelled views with wvn predict --labels and give that folder "
                              "with --heldout</p>")


# --- a study ----------------------------------------------------------------------------------


def study_page(folder: Path) -> str:
    title = f"wvn study: {folder.name}"
    body = [f"<h1>{_e(title)}</h1>", f"<p class=sub>{_e(str(folder.resolve()))}</p>", "<h2>Per config</h2>"]
    markdown = folder / "study.md"  # the table as wvn study prints it (mean +- std), and its caption
    body += _markdown_table(markdown.read_text()) if markdown.is_file() else [_csv_table(folder / "study.csv")]
    curves = folder / "loss_curves.png"
    if curves.is_file():
        body += ["<h2>Loss curves</h2>", _png(curves.read_bytes(), "loss curves per config")]
    body += ["<h2>Cells</h2>", _csv_table(folder / "cells.csv"),
             "<p class=note>definitions of the columns: docs/studies.md, \"The numbers\"; each cell's folder "
             "gets its own page with <code>wvn report CELL_FOLDER</code></p>"]
    return _page(title, body)


def _csv_table(path: Path) -> str:
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        return "<p class=note>empty</p>"
    return _table([tuple(_short(v) for v in r) for r in rows[1:]], header=True, names=rows[0])


def _short(value: str) -> str:
    """A CSV's full-precision number as a table shows it (4 significant digits); other text as it is."""
    return f"{float(value):.4g}" if _number(value) and "." in value else value


def _markdown_table(text: str) -> list[str]:
    """study.md's table (| a | b | rows) as HTML, and the paragraphs after it."""
    rows = [[c.strip() for c in line.strip().strip("|").split("|")] for line in text.splitlines()
            if line.startswith("|") and not set(line) <= set("|-: ")]
    after = [line for line in text.splitlines() if line.strip() and not line.startswith(("|", "#"))]
    return [_table([tuple(r) for r in rows[1:]], header=True, names=rows[0]) if rows else "",
            *(f"<p class=note>{_e(line)}</p>" for line in after)]


# --- pieces -----------------------------------------------------------------------------------


def _page(title: str, body: list[str]) -> str:
    return ("<!DOCTYPE html>\n<html lang=en><head><meta charset=utf-8>"
            "<meta name=viewport content='width=device-width, initial-scale=1'>"
            f"<title>{_e(title)}</title><style>{STYLE}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n")


def _table(rows: list[tuple], header: bool, names: list[str] | None = None) -> str:
    head = "<tr>" + "".join(f"<th>{_e(n)}</th>" for n in names) + "</tr>" if header and names else ""
    cells = []
    for row in rows:
        if header:
            cells.append("<tr>" + "".join(f"<td class={'num' if _number(v) else 'text'}>{_e(v)}</td>"
                                          for v in row) + "</tr>")
        else:
            cells.append(f"<tr><th>{_e(row[0])}</th><td>{_e(row[1])}</td></tr>")
    return f"<table>{head}{''.join(cells)}</table>"


def _number(text: str) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return False


def _figure(fig, alt: str) -> str:
    import matplotlib.pyplot as plt

    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=96)
    plt.close(fig)
    return _png(buffer.getvalue(), alt)


def _png(data: bytes, alt: str) -> str:
    return f"<img alt='{_e(alt)}' src='data:image/png;base64,{base64.b64encode(data).decode()}'>"


def _e(text: object) -> str:
    return html.escape(str(text), quote=True)
