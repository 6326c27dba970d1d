"""The static results page, ``results/index.html``.

No network: the style sheet and the sorting script (``static/page.css``, ``static/page.js``,
package data) are inlined, and the plots are referenced by relative paths.
"""
from __future__ import annotations

import html
import os
import urllib.parse
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

from benchmark.core.names import safe_name
from benchmark.data.store import atomic_write
from benchmark.report.format import sort_key
from benchmark.report.literature import LITERATURE_NOTE, REPORTED_LITERATURE
from benchmark.report.plots import CDF_PNG, PE_MAP_PREFIX, RMSE_PNG
from benchmark.report.table import (PAGE_KEYS, RANKING_NOTE, Column, SceneResults, columns, leaderboard_rows,
                                    meta_hash, meta_version)

_esc = html.escape


def static_text(name: str) -> str:
    """A file of the package's ``static/`` folder."""
    return resources.files(__package__).joinpath("static", name).read_text(encoding="utf-8")


def _href(path: Path, root: Path) -> str:
    """``path`` relative to the page's folder, URL-quoted."""
    return urllib.parse.quote(os.path.relpath(path, root).replace(os.sep, "/"))


# ------------------------------------------------------------------------- the leaderboard
def _th(col: Column) -> str:
    return (f'<th scope="col" class="{"text" if col.is_text else "num"}" '
            f'data-key="{_esc(col.key)}">{_esc(col.header())}</th>')


def _td(col: Column, v: Any) -> str:
    """A cell; numbers carry their exact value in ``data-sort`` for the sorting script."""
    if col.kind == "text":
        return f'<td class="text">{_esc(str(v))}</td>'
    if col.kind == "hash":
        return f'<td class="text" title="{_esc(str(v))}" data-sort="{_esc(str(v))}"><code>{_esc(col.text(v))}</code></td>'
    return f'<td data-sort="{sort_key(v)}">{_esc(col.text(v))}</td>'


def _leaderboard_html(rows: list[dict[str, Any]]) -> str:
    cols = columns(PAGE_KEYS)
    body = "\n".join("<tr>" + "".join(_td(c, r[c.key]) for c in cols) + "</tr>" for r in rows)
    return f"""<div class="table-wrap">
<table id="leaderboard" class="sortable">
<thead><tr>{"".join(_th(c) for c in cols)}</tr></thead>
<tbody>
{body}
</tbody>
</table>
</div>"""


# ------------------------------------------------------------------------ a scene's plots
def _scene_images(scene_dir: Path) -> list[Path]:
    """The PNGs of a scene's folder: RMSE, CDF, the PE maps, then any other."""
    if not scene_dir.is_dir():
        return []
    first = [scene_dir / n for n in (RMSE_PNG, CDF_PNG) if (scene_dir / n).is_file()]
    maps = sorted(p for p in scene_dir.glob(f"{PE_MAP_PREFIX}*.png") if p.is_file())
    rest = sorted(p for p in scene_dir.glob("*.png") if p.is_file() and p not in first and p not in maps)
    return first + maps + rest


def _caption(name: str) -> str:
    if name == RMSE_PNG:
        return "RMSE per axis and 3-D against the number of LEDs, with the Cramér–Rao bound (cf. the study's Fig. 5)"
    if name == CDF_PNG:
        return "Cumulative distribution of the positioning error per solver"
    if name.startswith(PE_MAP_PREFIX):
        return f"PE over the floor, solver {name[len(PE_MAP_PREFIX):-4]} (cf. the study's Fig. 4)"
    return name


def _figure(img: Path, root: Path) -> str:
    src, cap = _href(img, root), _caption(img.name)
    wide = ' class="wide"' if img.name.startswith(PE_MAP_PREFIX) else ""
    return (f'<figure{wide}><a href="{_esc(src)}"><img src="{_esc(src)}" alt="{_esc(cap)}" loading="eager"></a>'
            f"<figcaption>{_esc(cap)}</figcaption></figure>")


def _scene_html(scene: str, meta: Mapping[str, Any], scene_dir: Path, root: Path) -> str:
    figs = "".join(_figure(img, root) for img in _scene_images(scene_dir))
    summary = scene_dir / "summary.md"
    link = (f' · <a href="{_esc(_href(summary, root))}">tables (summary.md)</a>') if summary.is_file() else ""
    return (f'<section id="scene-{_esc(safe_name(scene))}"><h2>{_esc(str(scene))}</h2>'
            f'<p class="meta">occbench {_esc(meta_version(meta))} · dataset <code>{_esc(meta_hash(meta))}</code>{link}</p>'
            + (f'<div class="figs">{figs}</div>' if figs else "<p>No plots.</p>")
            + "</section>")


# -------------------------------------------------------------------------- the literature
def _literature_html() -> str:
    L = REPORTED_LITERATURE
    lit_rows = "".join(f'<tr><td class="text">{_esc(r["setting"])}</td><td>{_esc(r["leds"])}</td>'
                       f'<td>{_esc(r["total_rmse_cm"])}</td></tr>' for r in L["results"])
    oth_rows = "".join(f'<tr><td class="text">{_esc(r["system"])}</td><td>{r["leds"]}</td><td class="text">{_esc(r["type"])}</td>'
                       f'<td class="text">{_esc(r["extra_sensors"])}</td><td>{r["pe_cm"]:g}</td></tr>'
                       for r in L["other_systems"])
    return f"""<section class="literature" id="literature">
<h2>Reported in the literature (not measured by occbench)</h2>
<p class="note">{_esc(LITERATURE_NOTE)}</p>
<p>The reference study: <em>{_esc(L["study"])}</em>.</p>
<div class="table-wrap"><table id="literature-study">
<thead><tr><th class="text">setting</th><th>LEDs</th><th>total RMSE (cm)</th></tr></thead>
<tbody>{lit_rows}</tbody></table></div>
<p>PE map: {_esc(L["pe_map"])}</p>
<p>Other camera-based systems (the study's Table III, as reported by their authors):</p>
<div class="table-wrap"><table id="literature-systems">
<thead><tr><th class="text">system</th><th>LEDs</th><th class="text">type</th><th class="text">extra sensors</th><th>PE (cm)</th></tr></thead>
<tbody>{oth_rows}</tbody></table></div>
</section>"""


# ----------------------------------------------------------------------------- the page
def index_html(scene_results: SceneResults, root: Path, scene_dirs: Mapping[str, str | Path] | None = None,
               title: str = "occbench leaderboard") -> str:
    """The page's text, for a page in folder ``root`` (see :func:`write_index_html`)."""
    sections = []
    for scene, _, meta in scene_results:
        d = Path(scene_dirs[scene]) if scene_dirs and scene in scene_dirs else root / str(scene)
        sections.append(_scene_html(scene, meta, d, root))
    sections_html = "\n".join(sections)
    return f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{_esc(title)}</title>
<link rel="icon" href="data:,">
<style>
{static_text("page.css")}</style>
</head>
<body>
<h1>{_esc(title)}</h1>
<p>Generated by <code>occbench leaderboard</code>; do not edit by hand. Lengths in millimetres.
Click a column header to sort.</p>
<p class="note">{_esc(RANKING_NOTE)}</p>
{_leaderboard_html(leaderboard_rows(scene_results))}
{sections_html}
{_literature_html()}
<script>
{static_text("page.js")}</script>
</body>
</html>
"""


def write_index_html(scene_results: SceneResults, out_path: str | Path,
                     scene_dirs: Mapping[str, str | Path] | None = None,
                     title: str = "occbench leaderboard") -> Path:
    """Write the static results page ``out_path`` (``results/index.html``).

    The leaderboard of :func:`~benchmark.report.markdown.write_leaderboard` as one sortable table
    (click a header; numbers sort numerically, missing values last), then each scene's plots
    inline.  The plots are the PNGs found in ``scene_dirs[scene]`` (default: ``<out_path's
    folder>/<scene>``), referenced by relative paths; the page needs no network (inline CSS and
    JS, no external resource).
    """
    out_path = Path(out_path)
    atomic_write(out_path, index_html(scene_results, out_path.parent, scene_dirs, title))
    return out_path
