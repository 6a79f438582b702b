"""A self-contained ``report.html`` for one run: plots embedded as base64, the metrics, the config.

It needs no network and no files beside it, so it can be mailed or attached to an issue as is.
"""

from __future__ import annotations

import base64
import html
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from slam.fileio import atomic_write_text

_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:24px;color:#222;max-width:1150px}
h1{font-size:22px;margin:0 0 4px}h2{font-size:17px;margin:22px 0 8px;border-bottom:1px solid #ddd}
.sub{color:#666;font-size:13px;margin-bottom:12px}
table{border-collapse:collapse;font-size:13px}td,th{border:1px solid #ddd;padding:3px 8px;text-align:left}
td.v{text-align:right;font-variant-numeric:tabular-nums}tr.key td{font-weight:600;background:#f4f8ff}
.grid{display:flex;flex-wrap:wrap;gap:12px}.fig{flex:1 1 520px;max-width:560px}
.fig img{width:100%;border:1px solid #eee}.fig div{font-size:12px;color:#555}
pre{background:#f7f7f7;padding:8px;font-size:12px;overflow:auto;max-height:420px}
.ok{color:#176b1c}.bad{color:#a11}
"""


@dataclass(frozen=True)
class Figure:
    title: str
    path: Path


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}" if abs(v) < 1e5 else f"{v:.3e}"
    if isinstance(v, dict):
        return html.escape(json.dumps(v, sort_keys=True))
    return html.escape(str(v))


def _img(path: Path) -> str:
    data = base64.b64encode(Path(path).read_bytes()).decode("ascii")
    return f'<img alt="{html.escape(Path(path).name)}" src="data:image/png;base64,{data}">'


def render_report(
    title: str,
    subtitle: str,
    metrics: dict[str, Any],
    key_metrics: Sequence[str],
    figures: Sequence[Figure],
    config_yaml: str,
    checks: Sequence[tuple[str, bool]] = (),
    tables: Sequence[tuple[str, Sequence[str], Sequence[Sequence[Any]]]] = (),
) -> str:
    """The HTML text. ``key_metrics`` are shown first and highlighted; ``checks`` (label, passed);
    ``tables``: extra (title, header, rows) tables after the metrics (e.g. time per stage)."""
    rows = []
    for k in list(key_metrics) + sorted(k for k in metrics if k not in key_metrics):
        if k not in metrics:
            continue
        cls = ' class="key"' if k in key_metrics else ""
        rows.append(f"<tr{cls}><td>{html.escape(k)}</td><td class=v>{_fmt(metrics[k])}</td></tr>")
    check_html = ""
    if checks:
        items = "".join(
            f'<li class="{"ok" if ok else "bad"}">{"pass" if ok else "FAIL"}: {html.escape(label)}</li>' for label, ok in checks
        )
        check_html = f"<h2>Checks</h2><ul>{items}</ul>"
    extra = "".join(
        f"<h2>{html.escape(title)}</h2><table><tr>{''.join(f'<th>{html.escape(h)}</th>' for h in header)}</tr>"
        + "".join("<tr>" + "".join(f"<td class=v>{_fmt(c)}</td>" if isinstance(c, (int, float)) else f"<td>{_fmt(c)}</td>"
                                   for c in row) + "</tr>" for row in rows) + "</table>"
        for title, header, rows in tables)
    figs = "".join(
        f'<div class="fig">{_img(f.path)}<div>{html.escape(f.title)}</div></div>' for f in figures if Path(f.path).exists()
    )
    return (
        "<!doctype html><html><head><meta charset=utf-8>"
        f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>"
        f"<h1>{html.escape(title)}</h1><div class=sub>{html.escape(subtitle)}</div>"
        f"<h2>Metrics</h2><table><tr><th>metric</th><th>value</th></tr>{''.join(rows)}</table>"
        f"{extra}{check_html}<h2>Plots</h2><div class=grid>{figs}</div>"
        f"<h2>Effective configuration</h2><pre>{html.escape(config_yaml)}</pre>"
        "</body></html>\n"
    )


def write_report(path: Path | str, *args: Any, **kwargs: Any) -> Path:
    """Render (see ``render_report``) and write atomically."""
    return atomic_write_text(path, render_report(*args, **kwargs))
