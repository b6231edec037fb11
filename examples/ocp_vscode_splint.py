"""Build a splint and show its two parts, named and coloured, in VS Code's OCP CAD Viewer.

    pip install -e '.[viewer]'                       # ocp_vscode
    python examples/ocp_vscode_splint.py [SCAN.stl] [OUT]

Open the viewer first (VS Code: the OCP CAD Viewer extension, "OCP CAD Viewer:
Open Viewer"), or run ``python -m ocp_vscode`` for the standalone viewer in a
browser. Without a scan it builds the built-in synthetic forearm with hand into
``out/ocp_vscode``.
"""

import sys

from ocp_vscode import show

import splintcad as sc

COLOURS = {"top": "#d98c33", "bottom": "#4d8cd9"}  # the colours of Splint.to_cadquery()


def show_splint(splint) -> None:
    """Show each part under its label (``top``, ``bottom``) in its colour."""
    parts = list(splint.parts)
    show(*parts, names=[p.label for p in parts], colors=[COLOURS.get(p.label, "#999999") for p in parts])


source = sys.argv[1] if len(sys.argv) > 1 else "example"
out = sys.argv[2] if len(sys.argv) > 2 else "out/ocp_vscode"
result = sc.build(source, out, sc.DesignParams())
show_splint(result.splint)
print(f"shown {[p.label for p in result.splint.parts]}; files in {out}")
