"""The self-contained HTML page of a scene, which opens with no server and no network.

It inlines meshcat's JavaScript, the recorded scene, the overlay plots and the legend.
"""

from __future__ import annotations

import base64
import functools
import html
import io
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from string import Template
from typing import Any

import numpy as np

from ..model.arm import Arm
from .scene import load_meshcat


# -- overlays and the page -------------------------------------------------------------------
def _literal(text: str) -> str:
    r"""``text`` as matplotlib draws it literally: a ``$`` would start mathtext (``$\foo$``)."""
    return text.replace("$", r"\$")


def overlay_png(
    t: np.ndarray, overlays: Mapping[str, np.ndarray], joint_names: Sequence[str]
) -> tuple[bytes, float, float]:
    """Per-joint plot of the overlays against t, as PNG bytes and the axes' x extent (0..1)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    n = len(joint_names)
    fig = Figure(figsize=(5.2, 0.9 + 1.35 * n), dpi=100)
    FigureCanvasAgg(fig)
    axes = fig.subplots(n, 1, sharex=True, squeeze=False)[:, 0]
    for j, ax in enumerate(axes):
        for name, series in overlays.items():
            ax.plot(t, series[:, j], lw=1.2, label=_literal(name))
        ax.set_ylabel(_literal(joint_names[j]), fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
        ax.set_xlim(float(t[0]), float(t[-1]))
    axes[0].legend(fontsize=7, loc="upper right", ncols=min(len(overlays), 4))
    axes[-1].set_xlabel("t [s]", fontsize=8)
    height = fig.get_figheight()
    fig.subplots_adjust(left=0.17, right=0.97, top=1.0 - 0.25 / height, bottom=0.55 / height)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", metadata={"Software": None})
    box = axes[0].get_position()
    return buffer.getvalue(), float(box.x0), float(box.x1)


_PAGE = Template(
    """<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<link rel="icon" href="data:,">
<title>$title</title>
<style>
html, body { margin: 0; height: 100%; overflow: hidden; font-family: sans-serif; }
#layout { display: flex; height: 100vh; }
#view { position: relative; flex: 1 1 auto; min-width: 0; }
#meshcat-pane { width: 100%; height: 100vh; overflow: hidden; }
#caption { position: absolute; left: 8px; bottom: 8px; padding: 4px 8px; font-size: 13px;
  background: rgba(255, 255, 255, 0.85); border-radius: 4px; pointer-events: none; }
#panel { flex: 0 0 auto; width: $panel_width; overflow-y: auto; background: #fff;
  border-left: 1px solid #ccc; }
#controls { position: relative; padding-bottom: 22px; }
#controls .dg.main { position: static !important; width: 100% !important; }
#legend { margin: 6px 8px; font-size: 12px; color: #333; }
.overlay { position: relative; }
.overlay img { display: block; width: 100%; }
.cursor { position: absolute; top: 0; bottom: 0; width: 1px; background: #d62728;
  pointer-events: none; }
</style>
</head>
<body>
<div id="layout">
<div id="view"><div id="meshcat-pane"></div>
<div id="caption">$caption, t = <span id="caption-time">0.00</span> s
(<span id="caption-range"></span>)</div></div>
<aside id="panel"><div id="controls"></div>
<p id="legend">$legend</p>
$overlay
</aside>
</div>
<script>
$meshcat_js
</script>
<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
(function () {
  var commands = $commands;
  for (var i = 0; i < commands.length; i++) {
    var text = atob(commands[i]);
    var bytes = new Uint8Array(text.length);
    for (var k = 0; k < text.length; k++) { bytes[k] = text.charCodeAt(k); }
    viewer.handle_command_bytearray(bytes);
  }
})();
(function () {
  var info = $info;
  var animator = viewer.animator;
  document.getElementById("controls").appendChild(viewer.gui.domElement);
  viewer.gui.open();
  if (viewer.gui.__folders["Scene"]) { viewer.gui.__folders["Scene"].close(); }
  var end = info.t0 + info.duration;
  document.getElementById("caption-range").textContent =
    info.t0.toFixed(2) + " to " + end.toFixed(2) + " s";
  var label = document.getElementById("caption-time");
  var cursors = document.querySelectorAll(".cursor");
  function tick() {
    var tau = Math.min(Math.max(animator.time || 0, 0), info.duration);
    label.textContent = (info.t0 + tau).toFixed(2);
    var f = info.duration > 0 ? tau / info.duration : 0;
    for (var i = 0; i < cursors.length; i++) {
      var x0 = parseFloat(cursors[i].dataset.x0), x1 = parseFloat(cursors[i].dataset.x1);
      cursors[i].style.left = (100 * (x0 + (x1 - x0) * f)) + "%";
    }
    requestAnimationFrame(tick);
  }
  requestAnimationFrame(tick);
  window.adaptiveCtrl = {
    viewer: viewer,
    info: info,
    seek: function (tau) {
      animator.play();
      animator.pause();
      animator.seek(tau);
      animator.display_progress(Math.min(Math.max(tau, 0), info.duration));
    },
    play: function () { animator.play(); },
    pause: function () { animator.pause(); }
  };
})();
</script>
</body>
</html>
"""
)


@functools.cache
def _meshcat_js() -> str:
    path = Path(load_meshcat().__file__).parent / "viewer" / "dist" / "main.min.js"
    text = path.read_text(encoding="utf-8")
    return text.replace("</script", "<\\/script")


def page_html(
    commands: Sequence[bytes],
    *,
    title: str,
    caption: str,
    legend: str,
    t0: float,
    duration: float,
    overlay: tuple[bytes, float, float] | None,
) -> str:
    """The whole page of a recorded scene, as one HTML string.

    It holds meshcat's JavaScript, the recorded ``commands``, the caption and legend, and the
    overlay plot if any (PNG bytes, then the x range of its axes as fractions of its width).
    """
    block = ""
    if overlay is not None:
        png, x0, x1 = overlay
        src = "data:image/png;base64," + base64.b64encode(png).decode("ascii")
        block = (
            '<div class="overlay">'
            f'<img alt="per-joint signals against time" src="{src}">'
            f'<div class="cursor" data-x0="{x0:.5f}" data-x1="{x1:.5f}"></div>'
            "</div>"
        )
    encoded = [base64.b64encode(c).decode("ascii") for c in commands]
    return _PAGE.substitute(
        title=html.escape(title),
        caption=html.escape(caption),
        legend=html.escape(legend),
        overlay=block,
        panel_width="min(40vw, 560px)" if overlay is not None else "270px",
        meshcat_js=_meshcat_js(),
        commands=json.dumps(encoded),
        info=json.dumps({"t0": t0, "duration": duration}),
    )


def legend_text(arm: Arm, *, ghost: bool, trace: bool, overlays: Mapping[str, Any]) -> str:
    """What each thing in the scene is, in one line of plain text."""
    parts = ["Solid: the arm at q."]
    if ghost:
        parts.append("Translucent green: the desired motion q_d.")
    if trace:
        parts.append(f"Red line: the path of {arm.end_frame}.")
        if ghost:
            parts.append("Green line: its desired path.")
    if overlays:
        parts.append(
            f"Plots: {', '.join(overlays)} per joint; the red cursor follows the animation."
        )
    return " ".join(parts)
