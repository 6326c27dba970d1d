"""Tables, plots and leaderboards (``results/``).

- :func:`write_scene_report` → ``<out_dir>/metrics.csv``, ``metrics_by_captured.csv``,
  ``per_frame.csv``, ``summary.md`` and the plots ``rmse_vs_leds.png`` (the study's Fig. 5),
  ``pe_map_<solver>.png`` (its Fig. 4) and ``pe_cdf.png``;
- :func:`write_leaderboard` → ``results/LEADERBOARD.md``;
- :func:`write_index_html` → ``results/index.html``, a static page (no network: inline CSS and JS,
  images referenced relatively) with the sortable leaderboard and the plots.

Every file is written atomically (:func:`benchmark.data.store.atomic_write`) and carries no
timestamp, so that regenerating identical results gives identical files.

Ranking (leaderboard and page): within each scene, solvers are ranked by ``rmse_3d_m`` at the
scene's largest LED count (lower first; a solver with no successful frame has no RMSE and ranks
last), ties broken by ``fail_rate`` (lower first), then by name.  RMSE is over the non-failed frames
(see :mod:`benchmark.score.metrics`), so the fail rate is shown next to it in every table.

The study's own figures (:data:`REPORTED_LITERATURE`, from ``literature.yaml``) are printed in a
separate block as *reported in the literature*; they are data for the reader, never a target for
anything.

The modules: :mod:`.format` (how numbers and tables are written), :mod:`.table` (the columns of
every table and the ranked leaderboard rows), :mod:`.plots` (the figures and the pool that draws
them), :mod:`.markdown` (``summary.md``, ``LEADERBOARD.md``), :mod:`.html` (``index.html``, with
``static/page.css`` and ``static/page.js``), :mod:`.literature` and :mod:`.scene_report`.
"""
from __future__ import annotations

from benchmark.core.names import safe_name
from benchmark.report.format import fmt_mm, fmt_num, fmt_pct, fmt_sig, md_table
from benchmark.report.html import write_index_html
from benchmark.report.literature import LITERATURE_NOTE, REPORTED_LITERATURE
from benchmark.report.markdown import write_leaderboard
from benchmark.report.plots import plot_pe_cdf, plot_pe_map, plot_rmse_vs_leds
from benchmark.report.scene_report import write_scene_report
from benchmark.report.table import RANKING_NOTE, leaderboard_rows

__all__ = ["LITERATURE_NOTE", "RANKING_NOTE", "REPORTED_LITERATURE", "fmt_mm", "fmt_num", "fmt_pct",
           "fmt_sig", "leaderboard_rows", "md_table", "plot_pe_cdf", "plot_pe_map", "plot_rmse_vs_leds",
           "safe_name", "write_index_html", "write_leaderboard", "write_scene_report"]
