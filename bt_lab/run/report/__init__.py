"""A run folder's results and its self-contained HTML report.

The package, one part per module:

* ``reading``: the run folder read leniently (``read_run`` -> ``RunFolder``); every journal line goes
  through ``reading.parse_line``;
* ``summary``: ``summarise_results(folder)``, the ``results`` of ``summary.json`` (the titration's
  inflection points from the run's own curve, the final pH, the volumes per reagent, the images per vial
  with their final delta E (CIEDE2000), the motions, the failures), and the series the plots draw;
* ``outcomes``: the protocol tree (``tree_snapshot``, the ``tree`` event's fields; ``build_tree``) and each
  node's outcome from the journal (``node_outcomes``);
* ``plots``: matplotlib's inline SVG (timeline, titration, temperature, colour), matplotlib imported only
  when a report is drawn;
* ``html``: ``render_report`` / ``write_report``, the page from the templates in ``templates/``.

Conventions: times are seconds of the run's clock since the ``run_started`` event; volumes are mL (the
volume a dispenser reports as delivered); delta E is CIEDE2000 against the vial's first image.

``report_command(folder, out, err) -> int`` is ``bt-lab report DIR``'s work (0 written, 2 not a run folder,
a message and no traceback); ``cli.py`` parses the arguments and calls it.
"""

from __future__ import annotations

import sys
from pathlib import Path

from .html import render_report, thumbnail_data_uri, write_report
from .outcomes import Outcome, TreeNode, build_tree, node_outcomes, tree_snapshot
from .reading import NotARunFolder, RunFolder, parse_line, read_run
from .summary import actions, summarise_results, titration_curve

__all__ = ["RunFolder", "NotARunFolder", "read_run", "parse_line", "summarise_results", "write_report",
           "render_report", "report_command", "tree_snapshot", "build_tree", "node_outcomes",
           "Outcome", "TreeNode", "titration_curve", "thumbnail_data_uri"]

# the names the tests (and older callers) used before the report became a package
_actions = actions
_tree = build_tree


def report_command(folder, out=None, err=None) -> int:
    """``bt-lab report DIR``: (re)write a run folder's report and print its path. 0 when written; 2 when
    ``folder`` is not a run folder or cannot be read (a message on ``err``, no traceback)."""
    out = out or sys.stdout
    err = err or sys.stderr
    try:
        path = write_report(Path(folder))
    except NotARunFolder as exc:
        print(f"bt-lab report: {exc}", file=err)
        return 2
    except OSError as exc:
        print(f"bt-lab report: {folder}: {exc.strerror or exc}", file=err)
        return 2
    print(f"report -> {path}", file=out)
    return 0
