"""Matplotlib pictures of the intersection: one state to a PNG, a rollout to a GIF.

Vehicles are oriented boxes coloured by their true trait (red aggressive, green conservative),
with a grey bar showing the heading; the ego is blue; pedestrians are orange discs. An optional
text per vehicle slot (e.g. "0.93 | 1.2" for the inferred probability of being conservative and
the interactivity score) is written beside it.
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence

import numpy as np

from jaxnav.sim import layout as L

_COLOURS = {"ego": "#1f5fd6", "aggressive": "#d62728", "conservative": "#2ca02c", "ped": "#ff9f1c"}


def pyplot():
    """``(matplotlib.pyplot, matplotlib.patches)`` on the non-interactive Agg backend."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib import patches

    return plt, patches


def _draw_road(ax, layout: L.Layout):
    _, patches = pyplot()
    ext = 32.0
    w = L.ROAD_HALF_WIDTH
    ax.set_facecolor("#cfd8cf")
    ax.add_patch(patches.Rectangle((-ext, -w), 2 * ext, 2 * w, color="#5a5a5a", zorder=0))
    top = ext if layout.name == "four_way" else w
    ax.add_patch(patches.Rectangle((-w, -ext), 2 * w, top + ext, color="#5a5a5a", zorder=0))
    # lane centre markings
    ax.plot([-ext, -w], [0, 0], color="#f2d64b", lw=1, zorder=1)
    ax.plot([w, ext], [0, 0], color="#f2d64b", lw=1, zorder=1)
    ax.plot([0, 0], [-ext, -w], color="#f2d64b", lw=1, zorder=1)
    if layout.name == "four_way":
        ax.plot([0, 0], [w, ext], color="#f2d64b", lw=1, zorder=1)
    # stop lines on the stop-sign branches
    ax.plot([0, w], [-L.STOP_LINE, -L.STOP_LINE], color="white", lw=3, zorder=1)
    if layout.name == "four_way":
        ax.plot([-w, 0], [L.STOP_LINE, L.STOP_LINE], color="white", lw=3, zorder=1)
    # crosswalks (zebra stripes)
    for c in layout.crosswalks_in_use:
        axis, coord = L.CROSSWALKS[c]
        for k in np.arange(-w + 0.25, w, 0.8):
            if axis == 0:
                ax.add_patch(patches.Rectangle((coord - 1.5, k), 3.0, 0.45, color="white", alpha=0.8, zorder=1))
            else:
                ax.add_patch(patches.Rectangle((k, coord - 1.5), 0.45, 3.0, color="white", alpha=0.8, zorder=1))
    ax.set_xlim(-ext, ext)
    ax.set_ylim(-ext, ext)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def _box(ax, x, y, heading, colour, zorder=3):
    _, patches = pyplot()
    c, s = math.cos(heading), math.sin(heading)
    hl, hw = L.VEHICLE_LENGTH / 2, L.VEHICLE_WIDTH / 2
    corners = np.array([[hl, hw], [hl, -hw], [-hl, -hw], [-hl, hw]])
    rot = np.array([[c, -s], [s, c]])
    pts = corners @ rot.T + [x, y]
    ax.add_patch(patches.Polygon(pts, closed=True, color=colour, ec="black", lw=0.6, zorder=zorder))
    bar = np.array([[hl * 0.2, hw * 0.35], [hl * 0.85, hw * 0.35], [hl * 0.85, -hw * 0.35], [hl * 0.2, -hw * 0.35]])
    ax.add_patch(patches.Polygon(bar @ rot.T + [x, y], closed=True, color="#b0b0b0", zorder=zorder + 0.1))


def draw_state(ax, state, layout: L.Layout | str = "four_way", n_vehicles: int | None = None,
               labels: Sequence[str] | None = None, title: str | None = None, ego_present: bool = True):
    """Draw one (unbatched) ``EnvState`` on a matplotlib axis.

    Args:
      state: an unbatched :class:`jaxnav.sim.EnvState` (jax or numpy leaves).
      layout: a :class:`Layout` or its name.
      labels: optional text per vehicle slot (length N), drawn beside present vehicles.
      title: optional axis title.
      ego_present: draw the ego (False for the counterfactual world).
    """
    layout = L.LAYOUTS[layout] if isinstance(layout, str) else layout
    veh = {k: np.asarray(getattr(state.vehicles, k)) for k in ("s", "active", "trait")}
    n = veh["s"].shape[0] if n_vehicles is None else n_vehicles
    lanes = L.lane_arrays(layout, n)
    _draw_road(ax, layout)
    for i in range(n):
        if not veh["active"][i]:
            continue
        x, y = lanes["origin"][i] + lanes["direction"][i] * veh["s"][i]
        heading = math.atan2(lanes["direction"][i][1], lanes["direction"][i][0])
        colour = _COLOURS["aggressive"] if veh["trait"][i] == 1 else _COLOURS["conservative"]
        _box(ax, x, y, heading, colour)
        if labels is not None and labels[i]:
            ax.text(x + 1.5, y + 2.3, labels[i], fontsize=7, zorder=6, clip_on=True,
                    bbox=dict(boxstyle="round,pad=0.15", fc="white", alpha=0.75, lw=0))
    peds = {k: np.asarray(getattr(state.pedestrians, k)) for k in ("p", "crosswalk", "direction", "lateral", "active")}
    _, patches = pyplot()
    for j in range(peds["p"].shape[0]):
        if not peds["active"][j]:
            continue
        axis, coord = L.CROSSWALKS[int(peds["crosswalk"][j])]
        u = peds["direction"][j] * (peds["p"][j] - L.PEDESTRIAN_PATH / 2)
        x, y = (coord + peds["lateral"][j], u) if axis == 0 else (u, coord + peds["lateral"][j])
        ax.add_patch(patches.Circle((x, y), L.PEDESTRIAN_RADIUS * 1.4, color=_COLOURS["ped"], ec="black", lw=0.5, zorder=4))
    if ego_present:
        ex, ey, eh = L.ego_pose_np(float(np.asarray(state.ego.s)))
        _box(ax, ex, ey, eh, _COLOURS["ego"], zorder=5)
    if title:
        ax.set_title(title, fontsize=9)


def render_state(state, path: str | None = None, layout: L.Layout | str = "four_way",
                 labels: Sequence[str] | None = None, title: str | None = None, ego_present: bool = True,
                 size: float = 5.0) -> np.ndarray:
    """Render one state; write a PNG to ``path`` if given. Returns the RGB image ``[H, W, 3]`` uint8."""
    plt, _ = pyplot()
    fig, ax = plt.subplots(figsize=(size, size), dpi=100)
    draw_state(ax, state, layout, labels=labels, title=title, ego_present=ego_present)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    if path is not None:
        fig.savefig(path)
    plt.close(fig)
    buf.seek(0)
    from PIL import Image

    return np.asarray(Image.open(buf).convert("RGB"))


def unstack(states, index: int):
    """The ``index``-th element of a state pytree stacked over time (or batch)."""
    import jax

    return jax.tree.map(lambda x: np.asarray(x)[index], states)


def render_rollout(states, path: str, layout: L.Layout | str = "four_way",
                   labels: Sequence[Sequence[str]] | None = None, fps: int = 10, every: int = 1,
                   ego_present: bool = True, titles: Sequence[str] | None = None) -> int:
    """Write a GIF of a rollout. ``states`` is an ``EnvState`` stacked over time ``[T, ...]``.

    ``labels[t]`` gives the per-vehicle texts of frame t. Returns the number of frames written.
    """
    from PIL import Image

    T = int(np.asarray(states.time).shape[0])
    frames = []
    for t in range(0, T, every):
        img = render_state(unstack(states, t), None, layout, labels=None if labels is None else labels[t],
                           title=None if titles is None else titles[t], ego_present=ego_present, size=4.0)
        frames.append(Image.fromarray(img))
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=int(1000 * every / fps), loop=0)
    return len(frames)
