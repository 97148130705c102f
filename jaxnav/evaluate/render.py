"""Pictures of what a trained method did and inferred on the fixed scenarios: frames, GIFs
and a four-panel figure like the paper's Fig. 11."""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav.evaluate.api import check_args, check_manipulation, method_name, one_world
from jaxnav.evaluate.scenarios import compiled_method_trace, scenario_keys
from jaxnav.learn.rundir import compiled_config
from jaxnav.sim import layout as L
from jaxnav.sim import render as rnd

def slot_labels(p_cons, w, present, has_isi, has_is):
    out = []
    for i in range(len(present)):
        if not present[i]:
            out.append("")
            continue
        parts = []
        if has_isi:
            parts.append(f"{p_cons[i]:.2f}")
        if has_is:
            parts.append(f"{w[i]:.2f}")
        out.append(" | ".join(parts))
    return out


def legend(has_isi, has_is):
    parts = (["p(conservative)"] if has_isi else []) + (["interactivity"] if has_is else [])
    return " | ".join(parts)


def render(result, k: int = 4, out_dir: str | None = None, p_aggressive: float | None = None,
           layout: str | None = None, pedestrians: bool | None = None, manipulate: str = "none", key=None,
           seed: int = 0, every: int = 5, greedy: bool = True) -> dict:
    """Render the first ``k`` fixed evaluation scenarios of one seed.

    Writes ``out_dir/scenario_XXX/frame_TTT.png`` every ``every`` decisions until the episode ends,
    ``out_dir/scenario_XXX.gif`` and ``out_dir/four_frames.png`` (four evenly spaced frames of
    the first scenario, like the paper's Fig. 11). Surrounding vehicles are coloured by their
    true trait; each is labelled ``"p_cons | w"``: the inferred probability of being
    conservative and its interactivity score (only what the method has). ``out_dir`` defaults to
    ``<run_dir>/frames``. Returns ``{"frames": [...], "gifs": [...], "figure": path, "outcomes": [...]}``.
    """
    from PIL import Image


    check_args(1, layout, manipulate, None, None)
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
        raise ValueError(f"k (scenarios to render) must be >= 1, got {k!r}")
    if int(every) < 1:
        raise ValueError(f"every must be >= 1, got {every!r}")
    result, layout, env_params = one_world(result, p_aggressive, layout, pedestrians, "render")
    cfg = result.cfg
    spec = cfg.spec
    check_manipulation(manipulate, spec, f"isi={cfg.method.isi!r}")
    num_seeds = int(np.asarray(jax.tree.leaves(result.params)[0]).shape[0])
    if not 0 <= int(seed) < num_seeds:
        raise ValueError(f"seed must be an index in [0, {num_seeds}), got {seed!r}")
    params = jax.tree.map(lambda x: np.asarray(x)[int(seed)], result.params)
    cf_params = result.cf_params if spec.counterfactual else None
    fn = compiled_method_trace(compiled_config(cfg), layout, manipulate, bool(greedy), int(np.asarray(env_params.max_steps)))
    _, trace = fn(params, cf_params, env_params, scenario_keys(int(k), key), jnp.asarray(-1, jnp.int32))
    trace = jax.tree.map(np.asarray, trace)                                    # [K, T, ...]

    out_dir = out_dir or os.path.join(result.run_dir or ".", "frames")
    os.makedirs(out_dir, exist_ok=True)
    has_isi, has_is = spec.isi_head, spec.counterfactual
    n = cfg.world.n_vehicles
    k_dt = cfg.policy.decision_interval * L.DT                     # s per traced decision
    seconds = trace["state"].time.astype(np.float64) * L.DT        # [K, T] s at each decision
    frames, gifs, outcomes, first = [], [], [], None
    for i in range(int(k)):
        done = trace["done"][i]
        t_end = int(np.argmax(done)) if done.any() else done.shape[0] - 1
        outcome = ("completed" if trace["goal"][i, t_end] else "collision" if trace["collision"][i, t_end]
                   else "timeout")
        outcomes.append(dict(scenario=i, outcome=outcome, seconds=float(seconds[i, t_end] + k_dt)))
        sdir = os.path.join(out_dir, f"scenario_{i:03d}")
        os.makedirs(sdir, exist_ok=True)
        steps = list(range(0, t_end + 1, every))
        if steps[-1] != t_end:
            steps.append(t_end)
        images = []
        for t in steps:
            st = rnd.unstack(jax.tree.map(lambda x: x[i], trace["state"]), t)
            labels = slot_labels(trace["p_conservative"][i, t], trace["w"][i, t, 1:1 + n],
                                 np.asarray(st.vehicles.active), has_isi, has_is)
            title = f"{method_name(result)}  scenario {i}  t = {seconds[i, t]:.1f} s"
            if t == t_end:
                title += f"  ({outcome})"
            path = os.path.join(sdir, f"frame_{t:03d}.png")
            img = rnd.render_state(st, path, layout, labels=labels, title=title, size=4.0)
            images.append(Image.fromarray(img))
            frames.append(path)
        gif = os.path.join(out_dir, f"scenario_{i:03d}.gif")
        images[0].save(gif, save_all=True, append_images=images[1:], duration=int(1000 * every * k_dt),
                       loop=0)                                           # real time
        gifs.append(gif)
        if first is None:
            first = (t_end, i, outcome)
    figure = _four_panel(result, trace, first, layout, has_isi, has_is, os.path.join(out_dir, "four_frames.png"),
                         seconds)
    return {"frames": frames, "gifs": gifs, "figure": figure, "outcomes": outcomes, "dir": out_dir}


def _four_panel(result, trace, first, layout, has_isi, has_is, path, seconds):

    plt, _ = rnd.pyplot()
    t_end, i, outcome = first
    n = result.cfg.world.n_vehicles
    ts = sorted(set(int(round(x)) for x in np.linspace(0, t_end, 4)))
    fig, axes = plt.subplots(1, len(ts), figsize=(4 * len(ts), 4.3), dpi=100)
    axes = np.atleast_1d(axes)
    for j, (ax, t) in enumerate(zip(axes, ts)):
        st = rnd.unstack(jax.tree.map(lambda x: x[i], trace["state"]), t)
        labels = slot_labels(trace["p_conservative"][i, t], trace["w"][i, t, 1:1 + n],
                             np.asarray(st.vehicles.active), has_isi, has_is)
        rnd.draw_state(ax, st, layout, labels=labels, title=f"({'abcd'[j]}) t = {seconds[i, t]:.1f} s")
    legend_text = legend(has_isi, has_is)
    fig.suptitle(f"{method_name(result)}: scenario {i} ({outcome})" + (f"; labels: {legend_text}" if legend_text else "")
                 + "; green conservative, red aggressive (true traits)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
