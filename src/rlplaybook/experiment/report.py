"""`rlplaybook report RUN_DIR`: one self-contained HTML page about a run.

The page holds the summary, the alerts, the learning curves (inline SVG, drawn here with
matplotlib), the dashboard panels whose metrics the run logged (the seed's PPO / SAC /
model-based layouts), the full config, any visit heatmap PNG in the run directory
(embedded as a data URI), and the newest video `rlplaybook eval RUN --video` left in
RUN_DIR/videos/ (a data URI up to VIDEO_EMBED_MAX bytes; a larger one is linked by its
relative path, so it plays while the page stays beside the run's files). Nothing is fetched
from elsewhere when it opens: no scripts, fonts or servers.
"""

from __future__ import annotations

import base64
import glob
import html
import io
import json
import os
import re
from typing import Any

from rlplaybook.core.config import load_yaml
from rlplaybook.core.errors import ConfigError
from rlplaybook.experiment.plots import read_metrics
from rlplaybook.track.alerts import read_alerts
from rlplaybook.track.layouts import LAYOUTS, layouts_for

VIDEO_EMBED_MAX = 16 * 2**20  # bytes of MP4 embedded as a data URI; above: a relative link

STYLE = """
body{font-family:system-ui,sans-serif;margin:2em auto;max-width:1100px;color:#222}
h1{font-size:1.5em} h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:1.6em}
table{border-collapse:collapse;font-size:.9em} td,th{border:1px solid #ddd;padding:.25em .6em;text-align:left}
th{background:#f4f4f4} .grid{display:flex;flex-wrap:wrap;gap:8px} .panel{width:360px}
.panel svg{width:100%;height:auto}
.alert{color:#a40000} .ok{color:#176b00} code{background:#f4f4f4;padding:0 .2em}
"""


def _svg(rows: list[dict], tags: list[str], title: str, width: float = 4.6,
         height: float = 2.8) -> str | None:
    """One panel: every logged key matching a tag regex, against env steps, as inline SVG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = sorted({k for r in rows for k in r
                   if any(re.fullmatch(t, k) for t in tags) and isinstance(r[k], (int, float))})
    if not keys:
        return None
    fig, ax = plt.subplots(figsize=(width, height))
    for k in keys:
        pts = [(r["time/steps"], r[k]) for r in rows if k in r and "time/steps" in r]
        if pts:
            xs, ys = zip(*pts)
            ax.plot(xs, ys, linewidth=1.2, label=k, marker="o" if len(pts) < 3 else None)
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("env steps", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6, loc="best")
    fig.tight_layout()
    buf = io.StringIO()
    fig.savefig(buf, format="svg")
    plt.close(fig)
    svg = buf.getvalue()
    return svg[svg.find("<svg"):]  # drop the XML prolog so it sits inside HTML


def _table(pairs: list[tuple[str, Any]]) -> str:
    cells = "".join(f"<tr><th>{html.escape(str(k))}</th><td>{html.escape(_fmt(v))}</td></tr>"
                    for k, v in pairs)
    return f"<table>{cells}</table>"


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, (dict, list)):
        return json.dumps(v)
    return str(v)


def _heatmaps(run_dir: str) -> list[tuple[str, str]]:
    out = []
    for path in sorted(glob.glob(os.path.join(run_dir, "**", "*heatmap*.png"), recursive=True)):
        with open(path, "rb") as fh:
            out.append((os.path.relpath(path, run_dir), base64.b64encode(fh.read()).decode()))
    return out


def _video(run_dir: str, out_dir: str) -> str | None:
    """The newest MP4 under RUN_DIR/videos/ as a <video> element, or None."""
    from rlplaybook.experiment.video import latest_video

    path = latest_video(run_dir)
    if path is None:
        return None
    rel = os.path.relpath(path, run_dir)
    if os.path.getsize(path) <= VIDEO_EMBED_MAX:
        with open(path, "rb") as fh:
            src = "data:video/mp4;base64," + base64.b64encode(fh.read()).decode()
        note = ""
    else:  # relative to the page, which may be written elsewhere with `out`
        src = os.path.relpath(path, out_dir).replace(os.sep, "/")
        note = " (linked, not embedded: keep it beside the report)"
    return (f"<figure><video controls muted playsinline style='max-width:600px' "
            f"src='{html.escape(src)}'></video><figcaption>{html.escape(rel)}{note}</figcaption></figure>")


def build_report(run_dir: str, out: str | None = None) -> str:
    config_path = os.path.join(run_dir, "config.yaml")
    if not os.path.isfile(config_path):
        raise ConfigError(f"{run_dir!r} is not a run directory (no config.yaml)")
    config = load_yaml(config_path)
    rows = read_metrics(run_dir)
    summary: dict[str, Any] = {}
    if os.path.isfile(os.path.join(run_dir, "summary.json")):
        with open(os.path.join(run_dir, "summary.json"), encoding="utf-8") as fh:
            summary = json.load(fh)
    alerts = read_alerts(run_dir)
    algo, env = config.get("algo", "?"), config.get("env", "?")
    name = os.path.basename(os.path.normpath(run_dir))

    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(name)} report</title>"
             f"<style>{STYLE}</style></head><body>",
             f"<h1>Run report: {html.escape(name)}</h1>",
             f"<p><code>{html.escape(str(algo))}</code> on <code>{html.escape(str(env))}</code>, "
             f"seed {html.escape(str(config.get('seed', '?')))}, {len(rows)} metric events</p>",
             "<h2 id='summary'>Summary</h2>",
             _table(list(summary.items())) if summary else "<p>No summary.json: the run did not finish.</p>",
             f"<h2 id='alerts'>Alerts ({len(alerts)})</h2>"]
    if alerts:
        parts.append("<table><tr><th>step</th><th>rule</th><th>message</th></tr>" + "".join(
            f"<tr class='alert'><td>{a.get('time/steps')}</td><td>{html.escape(str(a.get('rule')))}</td>"
            f"<td>{html.escape(str(a.get('message')))}</td></tr>" for a in alerts) + "</table>")
    else:
        parts.append("<p class='ok'>No alerts were raised.</p>")
    parts.append("<h2 id='curves'>Learning curves</h2><div class='grid'>")
    for title, tags in (("Episode return", [r"episode/return_mean", r"episode/return"]),
                        ("Evaluation return", [r"eval/return_mean"])):
        svg = _svg(rows, tags, title, 5.4, 3.2)
        if svg:
            parts.append(f"<div class='panel' style='width:540px'>{svg}</div>")
    parts.append("</div>")
    for layout in layouts_for(str(algo)):
        title, panels = LAYOUTS[layout]
        drawn = [(t, _svg(rows, tags, t)) for t, tags in panels.items()]
        drawn = [(t, s) for t, s in drawn if s]
        if drawn:
            parts.append(f"<h2>Dashboard: {html.escape(title)}</h2><div class='grid'>")
            parts.extend(f"<div class='panel'>{s}</div>" for _, s in drawn)
            parts.append("</div>")
    heatmaps = _heatmaps(run_dir)
    if heatmaps:
        parts.append("<h2 id='heatmap'>State-visit heatmap</h2>")
        parts.extend(f"<figure><img alt='{html.escape(rel)}' src='data:image/png;base64,{data}' "
                     f"style='max-width:520px'><figcaption>{html.escape(rel)}</figcaption></figure>"
                     for rel, data in heatmaps)
    video = _video(run_dir, os.path.dirname(os.path.abspath(out or os.path.join(run_dir, "report.html"))))
    if video:
        parts.append("<h2 id='video'>Video</h2>")
        parts.append(video)
    parts.append("<h2 id='config'>Config</h2>")
    parts.append(_table(list(config.items())))
    parts.append("</body></html>\n")
    out = out or os.path.join(run_dir, "report.html")
    with open(out, "w", encoding="utf-8") as fh:
        fh.write("\n".join(parts))
    return out
