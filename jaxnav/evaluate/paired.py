"""Where a trained method loses: its episodes paired with a scripted policy's on the same fixed
scenarios.

:func:`paired` runs one seed (or several) of a trained method and a reference policy (by default
the label-free Bayes-filter planner ``planner_motion``) on the same scenario keys, with per-step
traces, and reduces each pair of episodes on the host to what a reader needs to see where the
learner loses:

* the **outcome pairs** (learner × reference, each of goal / collision / time-out), so "the
  learner times out where the planner completes" is one cell;
* each **collision** of the learner: what it hit (a pedestrian, a vehicle from the stop-sign
  branch, a priority vehicle that yields or one that does not), the other's trait, intention,
  speed and distance, the ego's speed, and how much earlier than the reference the learner went;
* each **time-out** of the learner where the reference completed: how long the ego stood
  (speed below :data:`WAIT_SPEED`), where it stood, when the reference went instead, and at that
  moment in the learner's episode the vehicle nearest its conflict point in time (the one the
  learner was waiting for): its kind, trait, intention, distance and time to the conflict point.

Both episodes start from the same reset and see the same simulator keys, but the traffic reacts to
the ego (yielders yield to it), so after the two egos part the two worlds differ: the vehicle
"waited for" is read in the learner's world at the reference's go time.

:func:`to_markdown` writes the report, :func:`picture` a losing scenario side by side.
"""

from __future__ import annotations

import dataclasses
import json
import os

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav.evaluate.api import check_args, method_name, one_world
from jaxnav.evaluate.baselines import compiled_policy_trace
from jaxnav.evaluate.scenarios import compiled_method_trace, scenario_keys
from jaxnav.learn.rundir import compiled_config
from jaxnav.policies import POLICIES, PolicyOptions
from jaxnav.sim import layout as L
from jaxnav.sim import render as rnd

OUTCOMES = ("goal", "collision", "timeout")
#: m/s: the ego counts as waiting below this speed
WAIT_SPEED = 0.5
#: the kinds of agent the ego can hit or wait for
KINDS = ("pedestrian", "stop-sign vehicle", "priority vehicle, yielding", "priority vehicle, not yielding")


def _fields(trace) -> dict:
    """The host arrays of a trace ``[B, T, ...]`` that the summaries read."""
    st = trace["state"]
    out = dict(time=st.time, ego_s=st.ego.s, ego_v=st.ego.v, veh_s=st.vehicles.s, veh_v=st.vehicles.v,
               veh_active=st.vehicles.active, trait=st.vehicles.trait, intention=st.vehicles.intention,
               done=trace["done"], goal=trace["goal"], collision=trace["collision"], contact=trace["contact"])
    out = {k: np.asarray(v) for k, v in out.items()}
    out["state"] = jax.tree.map(np.asarray, st)
    return out


def _vehicle_kind(slot: int, intention: int, lanes: dict) -> str:
    if lanes["vertical"][slot]:
        return KINDS[1]
    return KINDS[2] if intention == 0 else KINDS[3]


def summarise(f: dict, lanes: dict) -> list[dict]:
    """One dict per episode of the host fields ``f`` (:func:`_fields`) of ``B`` episodes:
    ``outcome``, ``end_s`` (the time of the last decision, s), ``go_s`` (when the ego's front
    passed its stop line by 0.5 m, s; ``None`` if never), ``wait_s`` (seconds stood below
    :data:`WAIT_SPEED` before the end), ``stop_gap_m`` (the ego's distance to its stop line at the
    end, m, > 0 behind it) and, for a collision, ``hit`` (kind, trait, intention, speeds, distance)."""
    n = f["veh_s"].shape[-1]
    out = []
    for i in range(f["done"].shape[0]):
        done = f["done"][i]
        t_end = int(np.argmax(done)) if done.any() else done.shape[0] - 1
        outcome = "goal" if f["goal"][i, t_end] else "collision" if f["collision"][i, t_end] else "timeout"
        times = f["time"][i, :t_end + 1].astype(np.float64) * L.DT
        dt = np.diff(np.append(times, times[-1] + (times[-1] - times[-2] if t_end else L.DT)))
        went = np.nonzero(f["ego_s"][i, :t_end + 1] > L.EGO_COMMIT_S)[0]
        rec = dict(outcome=outcome, end_s=float(times[-1]), go_s=float(times[went[0]]) if went.size else None,
                   wait_s=float(np.sum(dt * (f["ego_v"][i, :t_end + 1] < WAIT_SPEED))),
                   stop_gap_m=float(L.EGO_STOP_S - (f["ego_s"][i, t_end] + L.VEHICLE_LENGTH / 2)))
        if outcome == "collision":
            hit = np.nonzero(f["contact"][i, t_end])[0]
            rec["hit"] = _hit(f, lanes, i, t_end, int(hit[0]) if hit.size else -1, n)
        out.append(rec)
    return out


def _hit(f, lanes, i, t, agent, n) -> dict:
    """What the ego hit in episode ``i`` at decision ``t``: agent index ``agent`` (1..N vehicles,
    N+1.. pedestrians; -1 unknown)."""
    ego_v = float(f["ego_v"][i, t])
    if agent < 1:
        return dict(kind="unknown", ego_speed=ego_v)
    if agent > n:
        return dict(kind=KINDS[0], ego_speed=ego_v)
    j = agent - 1
    ex, ey, _ = L.ego_pose_np(float(f["ego_s"][i, t]))
    s = float(f["veh_s"][i, t, j])
    x, y = lanes["origin"][j] + lanes["direction"][j] * s
    return dict(kind=_vehicle_kind(j, int(f["intention"][i, t, j]), lanes), trait=int(f["trait"][i, t, j]),
                intention=int(f["intention"][i, t, j]), speed=float(f["veh_v"][i, t, j]), ego_speed=ego_v,
                distance=float(np.hypot(x - ex, y - ey)))


def waited_for(f: dict, lanes: dict, i: int, at_s: float) -> dict | None:
    """In episode ``i`` at time ``at_s`` (s): the present vehicle that reaches its ego conflict
    point soonest (distance ``ego_conflict_s - s`` >= -2 m, time = distance / max(speed, 0.5 m/s)),
    with its kind, trait, intention, distance (m), speed (m/s), time (s) and ``stopped`` (speed
    below :data:`WAIT_SPEED`: a yielder standing at its yield point for the ego is a standoff);
    ``None`` if none."""
    t = int(np.argmin(np.abs(f["time"][i].astype(np.float64) * L.DT - at_s)))
    d = lanes["ego_conflict_s"] - f["veh_s"][i, t]
    v = f["veh_v"][i, t]
    ok = f["veh_active"][i, t] & lanes["in_use"] & (d >= -2.0)
    if not ok.any():
        return None
    ttc = np.where(ok, np.maximum(d, 0.0) / np.maximum(v, 0.5), np.inf)
    j = int(np.argmin(ttc))
    return dict(kind=_vehicle_kind(j, int(f["intention"][i, t, j]), lanes), trait=int(f["trait"][i, t, j]),
                intention=int(f["intention"][i, t, j]), distance=float(d[j]), speed=float(v[j]), ttc=float(ttc[j]),
                stopped=bool(v[j] < WAIT_SPEED),
                ego_s=float(f["ego_s"][i, t]), ego_speed=float(f["ego_v"][i, t]))


@dataclasses.dataclass
class Paired:
    """The paired episodes of one setting: ``learner[s][i]`` / ``reference[i]`` summaries
    (:func:`summarise`) of seed ``s`` and scenario ``i``; ``waits[s]`` maps scenario ``i`` of a
    learner time-out where the reference completed to :func:`waited_for`'s record; ``example``
    (seed, scenario) of the first scenario the learner loses (collision first) and the reference
    completes, with both traces' host fields for :func:`picture`."""

    method: str
    against: str
    setting: dict
    seeds: list
    learner: list
    reference: list
    waits: list
    example: dict | None = None

    def tables(self) -> dict:
        """The aggregate numbers (summed over seeds; fractions of seeds x episodes)."""
        return _tables(self)

    def to_json(self, path: str) -> str:
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        data = dict(method=self.method, against=self.against, setting=self.setting, seeds=self.seeds,
                    tables=self.tables(), learner=self.learner, reference=self.reference,
                    waits=[{str(k): v for k, v in w.items()} for w in self.waits],
                    example=None if self.example is None else {k: self.example[k] for k in ("seed", "scenario", "kind")})
        tmp = path + ".tmp"
        with open(tmp, "w") as fh:
            json.dump(data, fh, indent=1)
        os.replace(tmp, path)
        return path


def paired(result, against: str = "planner_motion", episodes: int = 1000, p_aggressive: float | None = None,
           layout: str | None = None, pedestrians: bool | None = None, seeds=None, batch_size: int = 250,
           options: PolicyOptions = PolicyOptions(), key=None) -> Paired:
    """Pair a trained method's episodes with policy ``against``'s on ``episodes`` fixed scenarios
    at one ``p_aggressive`` (default: the training value), in the method's evaluation world
    (:func:`~jaxnav.evaluate.scenarios.eval_env_params`). ``batch_size`` scenarios are traced
    per compiled call (traces are ``[B, T]`` states). ``seeds``: the run's seed indices (default
    all). Raises ``ValueError`` for an unknown policy, a probability outside [0, 1] or a bad
    seed index, and :class:`jaxnav.checkpoint.CheckpointError` for a missing run."""
    if against not in POLICIES:
        raise ValueError(f"unknown policy {against!r} to compare with; choose one of {list(POLICIES)}")
    check_args(episodes, layout, "none", batch_size, None)
    result, layout, env_params = one_world(result, p_aggressive, layout, pedestrians, "paired")
    cfg = result.cfg
    num_seeds = int(np.asarray(jax.tree.leaves(result.params)[0]).shape[0])
    seed_idx = list(range(num_seeds)) if seeds is None else [int(s) for s in seeds]
    if not seed_idx or any(s < 0 or s >= num_seeds for s in seed_idx):
        raise ValueError(f"seeds must be indices in [0, {num_seeds}), got {seeds!r}")
    n, m, max_steps = cfg.world.n_vehicles, cfg.world.n_pedestrians, int(np.asarray(env_params.max_steps))
    lanes = L.lane_arrays(L.LAYOUTS[layout], n)
    learner_fn = compiled_method_trace(compiled_config(cfg), layout, "none", True, max_steps)
    reference_fn = compiled_policy_trace(against, layout, n, m, options, max_steps)
    cf_params = result.cf_params if cfg.spec.counterfactual else None
    keys = scenario_keys(int(episodes), key)
    bs = min(int(batch_size), int(episodes))

    def chunks():
        for start in range(0, int(episodes), bs):
            k = keys[start:start + bs]
            real = k.shape[0]
            if real < bs:
                k = jnp.concatenate([k, jnp.broadcast_to(k[-1:], (bs - real, 2))], 0)
            yield start, real, k

    reference, ref_fields = [], {}
    for start, real, k in chunks():
        f = _head(_fields(reference_fn(env_params, k)[1]), real)
        reference += summarise(f, lanes)
        ref_fields[start] = f
    learner, waits, example = [], [], None
    for s in seed_idx:
        params = jax.tree.map(lambda x: np.asarray(x)[s], result.params)
        rows, wait = [], {}
        for start, real, k in chunks():
            _, trace = learner_fn(params, cf_params, env_params, k, jnp.asarray(-1, jnp.int32))
            f = _head(_fields(trace), real)
            summ = summarise(f, lanes)
            for j, rec in enumerate(summ):
                ref = reference[start + j]
                if rec["outcome"] == "timeout" and ref["outcome"] == "goal" and ref["go_s"] is not None:
                    wait[start + j] = waited_for(f, lanes, j, ref["go_s"])
                lost = rec["outcome"] != "goal" and ref["outcome"] == "goal"
                better = example is None or (example["kind"] == "timeout" and rec["outcome"] == "collision")
                if lost and better:
                    pick = lambda fs: jax.tree.map(lambda v: v[j], fs)
                    example = dict(seed=s, scenario=start + j, kind=rec["outcome"], learner=pick(f),
                                   reference=pick(ref_fields[start]))
            rows += summ
        learner.append(rows)
        waits.append(wait)
    setting = dict(layout=layout, p_aggressive=float(np.asarray(env_params.p_aggressive)),
                   pedestrians=bool(env_params.pedestrians), episodes=int(episodes))
    return Paired(method=method_name(result), against=against, setting=setting, seeds=seed_idx, learner=learner,
                  reference=reference, waits=waits, example=example)


def _head(tree, n: int):
    """The first ``n`` episodes of every leaf (the padding of the last chunk dropped)."""
    return jax.tree.map(lambda v: v[:n], tree)


def _share(values, keys) -> dict:
    total = max(len(values), 1)
    return {k: sum(v == k for v in values) / total for k in keys}


def _median(values):
    values = [v for v in values if v is not None and np.isfinite(v)]
    return float(np.median(values)) if values else None


def _tables(p: Paired) -> dict:
    pairs = {f"{a}|{b}": 0 for a in OUTCOMES for b in OUTCOMES}
    hits, go_earlier, waits_s, stand, ref_go, waited = [], [], [], [], [], []
    for s, rows in enumerate(p.learner):
        for i, (rec, ref) in enumerate(zip(rows, p.reference)):
            pairs[f"{rec['outcome']}|{ref['outcome']}"] += 1
            if rec["outcome"] == "collision":
                hits.append(rec["hit"])
                if ref["outcome"] == "goal" and rec["go_s"] is not None and ref["go_s"] is not None:
                    go_earlier.append(ref["go_s"] - rec["go_s"])
            if rec["outcome"] == "timeout" and ref["outcome"] == "goal":
                waits_s.append(rec["wait_s"])
                stand.append(rec["stop_gap_m"])
                ref_go.append(ref["go_s"])
                if p.waits[s].get(i) is not None:
                    waited.append(p.waits[s][i])
    total = len(p.learner) * len(p.reference)
    vehicle_hits = [h for h in hits if "trait" in h]
    return dict(
        episodes=total,
        pairs={k: v / total for k, v in pairs.items()},
        learner={o: sum(pairs[f"{o}|{b}"] for b in OUTCOMES) / total for o in OUTCOMES},
        reference={o: sum(r["outcome"] == o for r in p.reference) / len(p.reference) for o in OUTCOMES},
        collisions=dict(
            count=len(hits), kind=_share([h["kind"] for h in hits], KINDS + ("unknown",)),
            aggressive=_share([h["trait"] for h in vehicle_hits], (1,)).get(1) if vehicle_hits else None,
            other_speed_median=_median([h.get("speed") for h in vehicle_hits]),
            ego_speed_median=_median([h["ego_speed"] for h in hits]),
            distance_median=_median([h.get("distance") for h in vehicle_hits]),
            went_earlier_s_median=_median(go_earlier), went_earlier_n=len(go_earlier)),
        timeouts=dict(
            count=len(waits_s), wait_s_median=_median(waits_s),
            behind_line=sum(g > 1.5 for g in stand) / max(len(stand), 1) if stand else None,
            never_went=None if not waits_s else sum(
                rec["go_s"] is None for rows in p.learner for rec, ref in zip(rows, p.reference)
                if rec["outcome"] == "timeout" and ref["outcome"] == "goal") / len(waits_s),
            reference_go_s_median=_median(ref_go),
            waited_for=dict(count=len(waited), kind=_share([w["kind"] for w in waited], KINDS[1:]),
                            aggressive=_share([w["trait"] for w in waited], (1,)).get(1) if waited else None,
                            stopped=_share([w["stopped"] for w in waited], (True,)).get(True) if waited else None,
                            ttc_s_median=_median([w["ttc"] for w in waited]),
                            distance_median=_median([w["distance"] for w in waited]))),
    )


def _fmt(v, pct=False):
    if v is None:
        return "–"
    return f"{100 * v:.1f} %" if pct else f"{v:.2f}"


def to_markdown(p: Paired) -> str:
    """The report of :func:`paired`: outcome pairs, collisions, time-outs."""
    t = p.tables()
    st = p.setting
    lines = [f"## {p.method} against {p.against}",
             "",
             f"{st['episodes']} fixed scenarios x {len(p.seeds)} seed(s), {st['layout']}, "
             f"p(Aggressive) {st['p_aggressive']:g}, pedestrians {'on' if st['pedestrians'] else 'off'}; "
             f"fractions of the {t['episodes']} paired episodes.",
             "",
             f"| {p.method} \\ {p.against} | " + " | ".join(OUTCOMES) + " | all |",
             "|---|" + "---:|" * (len(OUTCOMES) + 1)]
    for a in OUTCOMES:
        lines.append(f"| {a} | " + " | ".join(_fmt(t["pairs"][f"{a}|{b}"], True) for b in OUTCOMES)
                     + f" | {_fmt(t['learner'][a], True)} |")
    lines.append("| all | " + " | ".join(_fmt(t["reference"][b], True) for b in OUTCOMES) + " | 100 % |")
    c, w = t["collisions"], t["timeouts"]
    lines += ["", f"**Collisions of {p.method}** ({c['count']}): what it hit — "
              + ", ".join(f"{k} {_fmt(v, True)}" for k, v in c["kind"].items() if v)
              + f"; of the vehicles hit, aggressive {_fmt(c['aggressive'], True)}; median speed of the vehicle "
              f"{_fmt(c['other_speed_median'])} m/s, of the ego {_fmt(c['ego_speed_median'])} m/s, centre distance "
              f"{_fmt(c['distance_median'])} m. Where {p.against} completed the same scenario "
              f"({c['went_earlier_n']}), {p.method} passed its stop line a median {_fmt(c['went_earlier_s_median'])} s "
              f"before {p.against} did (negative: after).",
              "",
              f"**Time-outs of {p.method} where {p.against} completed** ({w['count']}): median time stood "
              f"{_fmt(w['wait_s_median'])} s; never past its stop line {_fmt(w['never_went'], True)}, ending more than "
              f"1.5 m behind it {_fmt(w['behind_line'], True)}; {p.against} went after a median "
              f"{_fmt(w['reference_go_s_median'])} s."]
    wf = w["waited_for"]
    if wf["count"]:
        lines.append(f"At that moment the vehicle nearest {p.method}'s conflict point ({wf['count']}): "
                     + ", ".join(f"{k} {_fmt(v, True)}" for k, v in wf["kind"].items())
                     + f"; aggressive {_fmt(wf['aggressive'], True)}; standing still {_fmt(wf['stopped'], True)} "
                     f"(a vehicle that stands for the ego while the ego stands for it); median "
                     f"{_fmt(wf['distance_median'])} m and {_fmt(wf['ttc_s_median'])} s from the conflict point.")
    if p.example is not None:
        lines += ["", f"Pictured: seed {p.example['seed']}, scenario {p.example['scenario']} "
                      f"({p.method}: {p.example['kind']}; {p.against}: goal)."]
    return "\n".join(lines) + "\n"


def picture(p: Paired, path: str, layout: str | None = None, panels: int = 4) -> str | None:
    """``panels`` moments of :attr:`Paired.example`, the learner's episode above the reference's
    at the same times (s), vehicles coloured by their true trait. ``None`` without an example."""
    if p.example is None:
        return None
    layout = layout or p.setting["layout"]
    ex = p.example
    rows = [(p.method, ex["learner"]), (p.against, ex["reference"])]
    ends = []
    for _, f in rows:
        done = f["done"]
        ends.append(int(np.argmax(done)) if done.any() else done.shape[0] - 1)
    t_last = max(float(f["time"][e]) * L.DT for (_, f), e in zip(rows, ends))
    moments = np.linspace(0.0, t_last, panels)
    plt, _ = rnd.pyplot()
    fig, axes = plt.subplots(2, panels, figsize=(3.6 * panels, 7.6), dpi=90)
    for r, ((name, f), end) in enumerate(zip(rows, ends)):
        times = f["time"][:end + 1].astype(np.float64) * L.DT
        for c, at in enumerate(moments):
            t = int(np.argmin(np.abs(times - at)))
            st = rnd.unstack(f["state"], t)
            tag = " (end)" if t == end else ""
            rnd.draw_state(axes[r, c], st, layout, title=f"{name}: t = {times[t]:.1f} s{tag}")
    fig.suptitle(f"scenario {ex['scenario']}, p(Aggressive) {p.setting['p_aggressive']:g}: {p.method} "
                 f"(top, {ex['kind']}) and {p.against} (bottom, goal); green conservative, red aggressive",
                 fontsize=10)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path

