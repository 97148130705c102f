"""The study command on its smoke tier: plan, cells, summaries, the generated report, resume
after a kill inside and between cells, a non-finite cell recorded as failed; the verdict logic
on hand-made summaries."""

import copy
import dataclasses
import glob
import json
import math
import os
import re

import numpy as np

import jaxnav
import pytest
import yaml
from scipy import stats

import study as study_cli
from jaxnav.study import SpecError, load_spec, plan
from jaxnav.study import cells as C
from jaxnav.study import claims as CL
from jaxnav.study import figures as F
from jaxnav.study import report as R
from jaxnav.study import results as RS
from jaxnav.study import tables as T
from jaxnav.study.compare import compare_dirs, compare_values, config_differences, stale_cells

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SPEC = os.path.join(ROOT, "studies", "paper.yaml")
CLAIMS = yaml.safe_load(open(SPEC))["claims"]

pytestmark = pytest.mark.slow    # trains two tiny cells


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    d = tmp_path_factory.mktemp("study")
    results, runs = str(d / "results"), str(d / "runs")
    assert study_cli.main(["--spec", SPEC, "--tier", "smoke", "--results", results, "--runs", runs, "--quiet"]) == 0
    return results, runs


def test_smoke_tier_writes_a_summary_per_cell_and_the_report(smoke):
    results, _ = smoke
    names = sorted(os.listdir(os.path.join(results, "cells")))
    assert names == ["base.json", "baselines.json", "isi_gt.json"]
    s = C.read_summary(results, "base")
    assert s["status"] == "done" and s["method"] == "Base" and s["config"]["ppo"]["total_env_steps"] == 128
    assert s["git_commit"] and s["hardware"]["cpu_count"] >= 1 and s["peak_rss_mib"] > 0 and s["wall_seconds"] > 0
    assert [r["p_aggressive"] for r in s["eval"]["p_sweep"]] == [0.5, 0.7, 0.9]
    assert s["curve"]["env_steps"][-1] == 128 and len(s["curve"]["per_seed"]) == 1
    text = open(os.path.join(results, "RESULTS.md")).read()
    for section in ("## Completion at p(Aggressive)", "## Every metric at p(Aggressive) 0.5",
                    "## Learning speed and stability", "## Internal-state manipulation", "## The T-junction",
                    "## Verdicts on the paper's claims"):
        assert section in text
    # every completion in the headline is the cell file's number
    for cell in ("base", "isi_gt"):
        row = C.read_summary(results, cell)["eval"]["p_sweep"]
        cells = [f"{r['completion_rate_mean']:.3f}" for r in row]
        line = next(ln for ln in text.splitlines() if f"(`{cell}`)" in ln)
        assert re.findall(r"\d\.\d{3}", line)[:3] == cells
    always_go = C.read_summary(results, "baselines")["eval"]["always_go"]["p_sweep"][0]["completion_rate_mean"]
    assert f"| *always_go* | {always_go:.3f} |" in text
    # claims the tier has no cells for are named as such
    assert "**not measurable here**" in text and "ISI(a) +76.9 % over Base" in text
    assert os.path.exists(os.path.join(results, "learning_curves.png"))
    # the drawn scenario: written beside the summaries, named in the summary and the report
    fig = C.read_summary(results, "isi_gt")["figure"]
    assert fig == "figures/isi_gt_four_frames.png" and os.path.getsize(os.path.join(results, fig)) > 1000
    assert f"]({fig})" in text and C.read_summary(results, "base")["figure"] is None


def test_report_regenerates_byte_for_byte_from_the_cell_files(smoke, tmp_path):
    results, _ = smoke
    copy = tmp_path / "results"
    os.makedirs(copy / "cells")
    for f in os.listdir(os.path.join(results, "cells")):   # the summaries alone (no figures, no run dirs)
        (copy / "cells" / f).write_bytes(open(os.path.join(results, "cells", f), "rb").read())
    assert study_cli.main(["--spec", SPEC, "--tier", "smoke", "--results", str(copy), "--report"]) == 0
    assert (copy / "RESULTS.md").read_bytes() == open(os.path.join(results, "RESULTS.md"), "rb").read()


def test_finished_cells_are_skipped_and_the_plan_says_so(smoke, capsys):
    results, runs = smoke
    before = {c: os.path.getmtime(C.cell_path(results, c)) for c in ("base", "isi_gt", "baselines")}
    assert study_cli.main(["--spec", SPEC, "--tier", "smoke", "--results", results, "--runs", runs, "--quiet"]) == 0
    assert {c: os.path.getmtime(C.cell_path(results, c)) for c in before} == before
    out = capsys.readouterr().out
    assert out.count(" done") >= 3 and "0.0 h still to run" in out


def test_kill_inside_and_between_cells_resumes(smoke, tmp_path, monkeypatch, capsys):
    results, _ = smoke
    p = plan(SPEC, "smoke", only=["base"], run_dir=str(tmp_path / "runs"))
    out = str(tmp_path / "results")

    def kill(done, rows):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):                      # killed after the first chunk of the cell
        C.run_cell(p.cells[0], p, out, on_chunk=kill)
    assert C.read_summary(out, "base") is None
    ckpt = os.path.join(p.cells[0].cfg.run.run_dir, p.cells[0].cfg.run.name, "checkpoints")
    assert os.listdir(ckpt)                                     # the interrupted cell left a checkpoint
    spent, processes = C.earlier_training(os.path.dirname(ckpt))  # and its training time to that chunk
    assert spent > 0 and processes == 1
    # the plan says where it resumes and counts only the updates left as still to run
    cell = p.cells[0]
    done, total = C.resume_update(cell), cell.cfg.num_updates
    assert 0 < done < total and done == cell.cfg.run.updates_per_chunk
    hour = dataclasses.replace(p, cells=(dataclasses.replace(cell, steps_per_s=cell.env_steps / 3600),))
    capsys.readouterr()
    study_cli.print_plan(hour, out)                             # the cell expects one hour in all
    text = capsys.readouterr().out
    assert f"resumes at update {done} of {total}" in text
    assert f"1.0 h in all, {1 - done / total:.1f} h still to run" in text
    study_cli.print_plan(hour, out, fresh=True)
    assert "to retrain" in (text := capsys.readouterr().out) and "1.0 h still to run" in text
    resumed = C.run_cell(p.cells[0], p, out)                    # resumes from it
    whole = C.read_summary(results, "base")                     # the uninterrupted smoke cell
    assert resumed["curve"] == whole["curve"] and resumed["eval"] == whole["eval"]
    # the resumed summary's training time adds both processes' time
    assert (whole["train_processes"], resumed["train_processes"]) == (1, 2)
    assert resumed["train_seconds"] > spent
    assert resumed["wall_seconds"] == pytest.approx(resumed["train_seconds"] + resumed["eval_seconds"])
    assert R.wall_hours(resumed).endswith(" (2)") and not R.wall_hours(whole).endswith(")")
    assert R.wall_hours({"wall_seconds": 5400.0}) == "1.50*"   # a summary without the count: last process only
    same = compare_dirs(results, out, only=["base"])            # the retraining reproduces the cell
    assert same["within"] and all(r["identical"] for r in same["cells"]["base"]["rows"])
    # killed between cells: the finished one is kept, the next runs on the second call
    calls = []

    def interrupted(cell, plan_, results_dir, quiet=True, on_chunk=None):
        calls.append(cell.name)
        raise KeyboardInterrupt

    monkeypatch.setattr(C, "run_cell", interrupted)
    args = ["--spec", SPEC, "--tier", "smoke", "--results", out, "--runs", str(tmp_path / "runs"), "--quiet",
            "--only", "base", "isi_gt"]
    assert study_cli.main(args) == 130 and calls == ["isi_gt"]   # base was done: skipped
    assert C.is_finished(out, "base") and not C.is_finished(out, "isi_gt")


def test_a_non_finite_cell_is_recorded_as_failed_and_the_study_goes_on(tmp_path, monkeypatch, capsys):
    def diverge(cfg, **kw):
        raise FloatingPointError("non-finite training metrics ['v_loss'] in updates 3..4; nothing of this chunk saved")

    monkeypatch.setattr(C, "train", diverge)
    out = str(tmp_path / "results")
    args = ["--spec", SPEC, "--tier", "smoke", "--results", out, "--runs", str(tmp_path / "runs"), "--quiet",
            "--only", "base", "isi_gt"]
    assert study_cli.main(args) == 1
    for cell in ("base", "isi_gt"):                              # both tried: the first failure did not stop it
        s = C.read_summary(out, cell)
        assert s["status"] == "failed" and "updates 3..4" in s["error"]
    text = open(os.path.join(out, "RESULTS.md")).read()
    assert "failed: `base` (non-finite training metrics" in text
    assert "updates 3..4" in capsys.readouterr().err


def test_dry_run_prints_the_default_plan_and_bad_names_are_refused(capsys, tmp_path):
    assert study_cli.main(["--spec", SPEC, "--tier", "default", "--dry-run", "--results", "/nonexistent"]) == 0
    out = capsys.readouterr().out
    with open(SPEC) as f:
        raw = yaml.safe_load(f)
    trained = len(raw["cells"]) - len(raw["tiers"]["default"]["exclude"])     # every cell but the paper protocol's
    assert f"tier default: {trained} cell(s), 1000 scenarios" in out and "full_t_junction" in out
    assert "paper_full" not in out
    hours = float(re.search(r"expected training time: ([0-9.]+) h", out).group(1))
    assert 5 < hours < 30
    assert study_cli.main(["--spec", SPEC, "--tier", "nope", "--dry-run"]) == 2
    assert "no tier 'nope'" in capsys.readouterr().err
    with pytest.raises(SpecError, match=r"--only names cell\(s\) \['zzz'\]"):
        plan(SPEC, "smoke", only=["zzz"])
    p = plan(SPEC, "paper")
    assert {c.name for c in p.cells} >= {"base", "isi_gt", "isi_a", "full"}
    assert all(c.cfg.ppo.total_env_steps == 10_000_000 and c.cfg.run.num_seeds == 3 for c in p.cells)
    assert next(c for c in p.cells if c.name == "paper_full").cfg.policy.input == "flat"
    # a cell's expected time divides by its own throughput entry: its name, its key, else default
    table = yaml.safe_load(open(SPEC))["throughput"]
    sps = {c.name: c.steps_per_s for c in p.cells}
    assert sps["paper_base"] == table["paper_flat"] and sps["paper_full"] == table["paper_full"]
    assert sps["isi_a"] == table["default"] and sps["base"] == table["base"]
    typo = tmp_path / "typo.yaml"
    typo.write_text(open(SPEC).read().replace("throughput: paper_flat}", "throughput: paper_flt}", 1))
    with pytest.raises(SpecError, match=r"cell 'paper_base' names throughput 'paper_flt'"):
        plan(str(typo), "paper")
    bad = tmp_path / "spec.yaml"
    bad.write_text(open(SPEC).read().replace("baselines_from: default", "baselines_from: nope"))
    with pytest.raises(SpecError, match=r"tier 'paper' baselines_from must name another tier, got 'nope'"):
        plan(str(bad), "paper")
    # a cell's budget is a fraction of its tier's; start_from names an earlier cell's run directory
    d = {c.name: c.cfg for c in plan(SPEC, "default", only=["distill_motion", "base_from_distill_motion"],
                                     run_dir="elsewhere").cells}
    assert d["distill_motion"].ppo.total_env_steps == 2_000_000
    assert d["base_from_distill_motion"].ppo.total_env_steps == 5_000_000
    assert d["base_from_distill_motion"].run.start_from == os.path.join("elsewhere", "default", "default_distill_motion")
    for old, new, match in (("budget: 0.4}", "budget: 1.5}", r"cell 'distill_motion' budget must be a fraction"),
                            ("start_from: distill_motion,", "start_from: full_zzz,",
                             r"cell 'base_from_distill_motion' start_from must name a cell listed before it")):
        bad.write_text(open(SPEC).read().replace(old, new))
        with pytest.raises(SpecError, match=match):
            plan(str(bad), "default")


# ------------------------------------------------------------------------------------------------
# the verdict logic on hand-made summaries (no training)
# ------------------------------------------------------------------------------------------------

def _cell(name, completion, trait=None, layout="four_way", timeout=None, collision=None):
    rows = []
    for p in (0.5, 0.7, 0.9):
        per = {"completion_rate": list(completion)}
        if trait is not None:
            per["trait_acc"] = list(trait)
        if timeout is not None:
            per["timeout_rate"], per["collision_rate"] = list(timeout), list(collision)
        rows.append({"p_aggressive": p, "per_seed": per,
                     **{f"{m}_mean": float(np.mean(v)) for m, v in per.items()}})
    return {"cell": name, "status": "done", "method": name, "config": {"world": {"layout": layout}},
            "eval": {"p_sweep": rows}}


def test_welch_is_scipys_and_the_verdicts_follow_the_numbers():
    a, b = [0.90, 0.92, 0.91], [0.50, 0.55, 0.52]
    d, p = RS.welch(a, b)
    assert math.isclose(d, np.mean(a) - np.mean(b)) and math.isclose(p, stats.ttest_ind(a, b, equal_var=False).pvalue)
    assert math.isnan(RS.welch([1.0], [0.5])[1])
    res = RS.Results({"base": _cell("base", b), "isi_a": _cell("isi_a", a),
                     "isi_a_lstm": _cell("isi_a_lstm", [0.90, 0.91, 0.93], trait=[0.7, 0.71, 0.69]),
                     "isi_a_tp": _cell("isi_a_tp", [0.88, 0.93, 0.90])})
    res.trained["isi_a"]["eval"]["p_sweep"][0]["per_seed"]["trait_acc"] = [0.8, 0.81, 0.79]
    verdicts = {c["claim"]: c["verdict"] for c in CL.claims(res, CLAIMS)}
    counted = R.verdict_count(CL.claims(res, CLAIMS))
    n = {v: list(verdicts.values()).count(v) for v in (CL.HOLDS, CL.PARTLY, CL.NOT, CL.UNMEASURED)}
    assert counted == (f"{len(verdicts)} claims, {len(verdicts) - n[CL.UNMEASURED]} measured: holds {n[CL.HOLDS]}, "
                       f"partly {n[CL.PARTLY]}, does not hold {n[CL.NOT]}; not measurable here {n[CL.UNMEASURED]}.")
    assert n[CL.HOLDS] >= 2 and n[CL.UNMEASURED] >= 1
    assert verdicts["ISI(a) +76.9 % over Base"] == CL.HOLDS                  # +75 %, significant
    assert verdicts["ISI(a) beats ISI(a)-LSTM"] == CL.NOT                     # inside the noise
    assert verdicts["ISI(a) infers better than ISI(a)-LSTM"] == CL.HOLDS
    assert verdicts["TP adds to ISI(a)"] == CL.NOT
    assert verdicts["GAT beats GCN / SAGE"] == CL.UNMEASURED
    # a seed stuck in training is named where it widens the noise
    stuck_lstm = {**res.trained["isi_a_lstm"], "curve": {"env_steps": [1, 2], "per_seed": [[0.5, 0.9], [0.0, 0.0], [0.4, 0.9]]}}
    res_stuck = RS.Results({**res.cells, "isi_a_lstm": stuck_lstm})
    why = {c["claim"]: c["reason"] for c in CL.claims(res_stuck, CLAIMS)}["ISI(a) beats ISI(a)-LSTM"]
    assert why.startswith(f"{CL.NOISE}, widened by 1 of 3 seeds of `isi_a_lstm` stuck in training"), why
    assert "stuck" not in {c["claim"]: c["reason"] for c in CL.claims(res, CLAIMS)}["ISI(a) beats ISI(a)-LSTM"]
    # cells with identical training curves are named as one training, in the table's text and the reasons
    curve = {"env_steps": [1, 2], "per_seed": [[0.5, 0.9], [0.6, 0.9], [0.4, 0.9]]}
    other = {"env_steps": [1, 2], "per_seed": [[0.5, 0.9], [0.6, 0.9], [0.4, 0.8]]}
    shared = RS.Results({**res.cells, "isi_a": {**res.trained["isi_a"], "curve": curve},
                        "isi_a_lstm": {**res.trained["isi_a_lstm"], "curve": dict(curve)},
                        "isi_a_tp": {**res.trained["isi_a_tp"], "curve": other}})
    assert RS.same_training(shared) == [["isi_a", "isi_a_lstm"]] and RS.same_training(res) == []
    why = {c["claim"]: c["reason"] for c in CL.claims(shared, CLAIMS)}
    assert "`isi_a` and `isi_a_lstm` train the same policy" in why["ISI(a) beats ISI(a)-LSTM"]
    assert "same policy" not in why["TP adds to ISI(a)"]
    assert "`isi_a`, `isi_a_lstm` (configuration (a)" in T.shared_text(shared) and T.shared_text(res) == ""
    # transfer: Base's pair alone gives at most "partly"; the full method's pair decides
    def t_cells(transferred, there, name):
        four = _cell(name, [0.9, 0.9, 0.9])
        four["eval"]["t_junction"] = _cell(name, transferred)["eval"]["p_sweep"]
        return {name: four, f"{name}_t_junction": _cell(f"{name}_t_junction", there, layout="t_junction")}
    transfer = lambda cells: {c["claim"]: c for c in CL.claims(RS.Results(cells), CLAIMS)}["Transfer ≈ trained on the T-junction"]
    base_only = transfer(t_cells([0.92, 0.925, 0.915], [0.93, 0.92, 0.925], "base"))
    assert base_only["verdict"] == CL.PARTLY and base_only["measured"].startswith("base: transferred 0.920")
    worse = {**t_cells([0.92, 0.925, 0.915], [0.93, 0.92, 0.925], "base"), **t_cells([0.5, 0.52, 0.51], [0.9, 0.91, 0.92], "full")}
    assert transfer(worse)["verdict"] == CL.NOT
    # the GNNs: completion averaged over the p levels, one test per pair
    gnn = lambda sage: {c["claim"]: c for c in CL.claims(RS.Results(
        {"full": _cell("full", [0.85, 0.86, 0.84]), "full_gcn": _cell("full_gcn", [0.84, 0.86, 0.83]),
         "full_sage": _cell("full_sage", sage)}), CLAIMS)}["GAT beats GCN / SAGE"]
    assert gnn([0.83, 0.85, 0.84])["verdict"] == CL.HOLDS
    assert gnn([0.86, 0.85, 0.87])["verdict"] == CL.PARTLY                 # better by mean, inside the noise
    better = gnn([0.90, 0.91, 0.905])
    assert better["verdict"] == CL.NOT and better["reason"] == "ST-SAGE shown better"
    assert better["measured"].startswith("completion averaged over p(Aggr) 0.5 / 0.7 / 0.9: vs GCN Δ = +0.007")
    assert "vs SAGE Δ = -0.055" in better["measured"] and "at p(Aggr) 0.5: -0.055, 0.7: -0.055, 0.9: -0.055" in better["measured"]
    # one line per machine as described (the kernel build differs from one VM to the next)
    hw = dict(processor="x86_64", cpu_count=2, devices=["cpu"], jax="0.10.2")
    two = RS.Results({n: {**_cell(n, a), "hardware": {**hw, "platform": f"Linux-{n}"}} for n in ("base", "isi_a")})
    assert R.machine_lines(two) == ["Measured on: x86_64, 2 cores, cpu, jax 0.10.2."]
    two.cells["isi_a"]["hardware"]["cpu_count"] = 16
    assert R.machine_lines(two) == ["Measured on: x86_64, 16 cores, cpu, jax 0.10.2 (`isi_a`).",
                                    "Measured on: x86_64, 2 cores, cpu, jax 0.10.2 (`base`)."]
    # an unmeasurable claim names the cells it still needs, not those that finished
    measured = {c["claim"]: c["measured"] for c in CL.claims(res, CLAIMS)}
    assert measured["ISI(a) beats ISI(c)"] == "cells missing: `isi_c`"
    assert measured["GAT beats GCN / SAGE"] == "cells missing: `full`, `full_gcn`, `full_sage`"
    small = RS.Results({"base": _cell("base", b), "isi_a": _cell("isi_a", [0.62, 0.63, 0.64])})
    assert {c["claim"]: c["verdict"] for c in CL.claims(small, CLAIMS)}["ISI(a) +76.9 % over Base"] == CL.PARTLY
    # the learning-speed measure: first crossing of the smoothed curve, never = None; stuck seeds
    curve = {"env_steps": [1, 2, 3, 4, 5, 6], "per_seed": [[0, 0.9, 0.9, 0.9, 0.9, 0.9], [0, 0, 0, 0, 0.1, 0.2]]}
    assert RS.steps_to(curve, 0.8, smooth=2) == [3.0, None] and RS.stuck(curve) == [False, True]


def test_the_specs_claims_are_checked_and_a_new_entry_is_judged_by_its_kind(tmp_path):
    spec = yaml.safe_load(open(SPEC))
    assert [c["name"] for c in load_spec(SPEC)["claims"]] == [c["name"] for c in CLAIMS]
    kinds_table = open(os.path.join(ROOT, "docs", "study.md")).read().split("| kind | keys | holds when |")[1].split("\n\n")[0]
    documented = re.findall(r"^\| `(\w+)` \|", kinds_table, re.MULTILINE)
    assert documented == list(CL.KINDS) and {c["kind"] for c in CLAIMS} <= set(CL.KINDS)   # docs/study.md's table
    at = {c["name"]: i for i, c in enumerate(CLAIMS)}
    lstm, isi_b, cons, isi_e = (at[n] for n in ("ISI(a) beats ISI(a)-LSTM", "ISI(a) beats ISI(b)",
                                                "Cons→Aggr: fewer collisions, more time-outs", "ISI(e) minor"))

    def refused(change, match):
        s = copy.deepcopy(spec)
        change(s)
        path = tmp_path / "spec.yaml"
        path.write_text(yaml.safe_dump(s, allow_unicode=True, sort_keys=False))
        with pytest.raises(SpecError, match=match):
            load_spec(str(path))

    refused(lambda s: s["claims"][0].update(kind="triple"),
            r"claim 0 'ISI\(a\) \+76.9 % over Base': unknown kind 'triple'; choose from \['pair'")
    refused(lambda s: s["claims"][lstm].update(b="isi_z"), rf"claim {lstm} .*'b' names unknown cell 'isi_z'")
    refused(lambda s: s["claims"][isi_b].pop("a"), rf"claim {isi_b} 'ISI\(a\) beats ISI\(b\)': missing key\(s\) \['a'\]")
    refused(lambda s: s["claims"][isi_b].update(metrc="trait_acc"), rf"claim {isi_b} .*unknown key\(s\) \['metrc'\]")
    refused(lambda s: s["claims"][isi_b].update(metric="trait_accuracy"), r"'metric' names unknown metric 'trait_accuracy'")
    refused(lambda s: s["claims"][cons].update(test="cons2agr"), rf"claim {cons} .*'test' names unknown test 'cons2agr'")
    refused(lambda s: s["claims"][isi_e]["compare"][1].update(b="nope"),
            rf"claim {isi_e} 'ISI\(e\) minor': 'compare' comparison 1: 'b' names unknown cell 'nope'")
    refused(lambda s: s["claims"][cons]["expect"].update(collision_rate="down"), r"'expect' must be one of \['higher'")
    refused(lambda s: s["claims"][1].update(section="appendix"), r"'section' must be one of \['claims', 'paper_protocol', 'intention'\]")
    refused(lambda s: s["claims"].append(dict(s["claims"][lstm])),
            rf"claim {len(CLAIMS)} 'ISI\(a\) beats ISI\(a\)-LSTM': the name is used twice")

    def no_p_sweep(s):
        del s["tests"]["p_sweep"]
        for t in s["tiers"].values():
            t.pop("tests", None)
    refused(no_p_sweep, r"claim 0 .*'test' \(default 'p_sweep'\) names unknown test 'p_sweep'")
    refused(lambda s: s.update(claims={"a": 1}), r"'claims' must be a list")
    # a new claim is a spec entry: a pair of cells, judged like the paper's
    entry = {"name": "GT beats Base", "paper": "told the true states, Base completes more", "kind": "pair",
             "a": "isi_gt", "b": "base", "why_not": "the states are plain to see"}
    res = RS.Results({"base": _cell("base", [0.50, 0.55, 0.52]), "isi_gt": _cell("isi_gt", [0.90, 0.92, 0.91])})
    (verdict,) = CL.claims(res, [entry])
    assert verdict["verdict"] == CL.HOLDS and verdict["measured"].startswith("completion isi_gt 0.910 ± 0.010 vs base")
    (verdict,) = CL.claims(res, [{**entry, "a": "base", "b": "isi_gt"}])
    assert verdict["verdict"] == CL.NOT and verdict["reason"] == "the opposite is shown; the states are plain to see"


def test_intention_flip_verdicts_and_table_follow_the_numbers():
    def flipped(name, collision, timeout):
        c = _cell(name, [0.8, 0.8, 0.8], timeout=[0.10, 0.11, 0.09], collision=[0.10, 0.09, 0.11])
        c["eval"]["yield2not"] = _cell(name, [0.7] * 3, timeout=timeout, collision=collision)["eval"]["p_sweep"][:1]
        c["eval"]["not2yield"] = _cell(name, [0.7] * 3, timeout=[0.10, 0.11, 0.09],
                                       collision=[0.10, 0.09, 0.11])["eval"]["p_sweep"][:1]
        return c

    planner = {"p_sweep": [{"p_aggressive": 0.5, "per_seed": {"completion_rate": [0.98], "collision_rate": [0.01],
                                                              "timeout_rate": [0.01]}}],
               "yield2not": [{"p_aggressive": 0.5, "per_seed": {"completion_rate": [0.70], "collision_rate": [0.0],
                                                                "timeout_rate": [0.30]}}]}
    res = RS.Results({"full": flipped("full", [0.02, 0.03, 0.02], [0.30, 0.31, 0.29]),
                     "baselines": {"cell": "baselines", "eval": {"planner_informed": planner}}})
    verdicts = CL.intention_verdicts(res, CLAIMS)
    assert [v["verdict"] for v in verdicts] == [CL.HOLDS, CL.NOT]     # told yielders do not yield: waits more
    assert verdicts[0]["claim"] == "Yield to Not Yield: fewer collisions, more time-outs"
    assert "*planner_informed*: collision 0.010 → 0.000, timeout 0.010 → 0.300" in verdicts[0]["measured"]
    # the reason follows the numbers: each metric that did not move as expected, and how
    assert verdicts[0]["reason"] == ""
    assert verdicts[1]["reason"] == ("the collision moves inside the seed noise (p = 1.000); "
                                     "the timeout moves inside the seed noise (p = 1.000)")
    other_way = RS.Results({**res.cells, "full": flipped("full", [0.30, 0.31, 0.29], [0.30, 0.31, 0.29])})
    assert CL.intention_verdicts(other_way, CLAIMS)[0]["reason"] == "the collision moves the other way"
    # where the told planner does not move a metric the expected way either, its change is given
    still = {**planner, "yield2not": [{"p_aggressive": 0.5, "per_seed": {"completion_rate": [0.70],
                                                                         "collision_rate": [0.01], "timeout_rate": [0.30]}}]}
    same = RS.Results({**res.cells, "full": flipped("full", [0.10, 0.09, 0.11], [0.30, 0.31, 0.29]),
                       "baselines": {"cell": "baselines", "eval": {"planner_informed": still}}})
    (first, _) = CL.intention_verdicts(same, CLAIMS)
    assert first["verdict"] == CL.PARTLY and first["reason"] == (
        "the collision moves inside the seed noise (p = 1.000) (*planner_informed*, told the flips, moves it +0.000)")
    table = T.intention_table(res)
    assert len(table) == 2 + 3 + 3 and "| *planner_informed* | Yield to Not Yield | 0.700 | 0.000 | 0.300 |" in table
    assert [v["verdict"] for v in CL.intention_verdicts(RS.Results({"base": _cell("base", [0.5] * 3)}), CLAIMS)] == \
        [CL.UNMEASURED, CL.UNMEASURED]


def test_every_committed_cell_was_trained_on_the_config_its_entry_loads_now(tmp_path, capsys):
    """The committed summaries of both tiers hold what their spec entries load today; a changed
    entry (here a summary edited to another rate) is named with its keys, and the dry run says so."""
    for tier in ("default", "paper"):
        assert stale_cells(plan(SPEC, tier), os.path.join(ROOT, "results", tier)) == {}, tier
    results = tmp_path / "results"
    (results / "cells").mkdir(parents=True)
    summary = json.load(open(os.path.join(ROOT, "results", "default", "cells", "base.json")))
    summary["config"]["ppo"]["lr_policy"] = 5e-4
    (results / "cells" / "base.json").write_text(json.dumps(summary))
    p = plan(SPEC, "default", only=["base", "isi_a"])
    assert stale_cells(p, str(results)) == {"base": ["ppo.lr_policy"]}
    study_cli.print_plan(p, str(results))
    out = capsys.readouterr().out
    assert "done on another config (ppo.lr_policy): --only base --fresh retrains it" in out
    assert re.search(r"^isi_a .* to run$", out, re.MULTILINE)


def test_every_variant_config_is_a_cell_of_the_spec():
    cells = yaml.safe_load(open(SPEC))["cells"]
    configs = {c["config"] for c in cells.values()}
    variants = sorted(os.path.relpath(f, ROOT).replace(os.sep, "/")
                      for f in glob.glob(os.path.join(ROOT, "configs", "variants", "*.yaml")))
    assert variants and [v for v in variants if v not in configs] == [], "add a cell to studies/paper.yaml"


def _finished(name, layout="four_way"):
    """A finished summary as a cell leaves it, every figure 0.8 (two seeds)."""
    rows = [{"p_aggressive": p, "per_seed": {m: [0.8, 0.8] for m in ("completion_rate", "collision_rate", "timeout_rate")}}
            for p in (0.5, 0.7, 0.9)]
    return {"cell": name, "status": "done", "method": f"M-{name}", "wall_seconds": 3600.0, "train_processes": 1,
            "git_commit": "0123456789ab", "hardware": {}, "eval": {"p_sweep": rows},
            "config": {"world": {"layout": layout}, "run": {"num_seeds": 2}, "ppo": {"total_env_steps": 100},
                       "encoder": {"kind": "gat"}}}


def test_every_cell_and_baseline_of_the_spec_reaches_a_report_table_in_the_spec_order(tmp_path):
    spec = yaml.safe_load(open(SPEC))
    spec["cells"]["brand_new"] = {"config": "configs/variants/base.yaml"}        # a cell the code has never heard of
    path = tmp_path / "spec.yaml"
    path.write_text(yaml.safe_dump(spec, allow_unicode=True, sort_keys=False))
    layouts = {n: (c.get("overrides") or {}).get("world.layout", "four_way") for n, c in spec["cells"].items()}
    os.makedirs(tmp_path / "results" / "cells")
    for name, layout in layouts.items():
        (tmp_path / "results" / "cells" / f"{name}.json").write_text(json.dumps(_finished(name, layout)))
    policies = {b: _finished(b)["eval"] for b in reversed(spec["baselines"])}
    (tmp_path / "results" / "cells" / "baselines.json").write_text(json.dumps({"cell": "baselines", "eval": policies}))
    text = R.report_text(str(tmp_path / "results"), str(path), "default")
    tables = text[text.index("\n## "):text.index("## Verdicts")]
    assert [n for n in spec["cells"] if f"(`{n}`" not in tables] == []
    headline = tables[:tables.index("\n## ", 1)]
    rows = [n for n in spec["cells"] if f"(`{n}`)" in headline]
    assert rows == [n for n, layout in layouts.items() if layout == "four_way"] and rows[-1] == "brand_new"
    at = [headline.index(f"(`{n}`)") for n in rows] + [headline.index(f"| *{b}* |") for b in spec["baselines"]]
    assert at == sorted(at)                       # the spec's cells, then its baselines, each in the spec's order
    # a finished cell or a policy the spec does not name still gets its rows, after the spec's
    res = RS.Results({**{n: _finished(n) for n in ("zeta", "base", "alpha")},
                      "baselines": {"cell": "baselines", "eval": {b: {} for b in ("gap", "planner_x", "always_go")}}},
                     order=["base"], baseline_order=["always_go", "gap"])
    assert RS.method_cells(res) == ["base", "alpha", "zeta"]
    assert RS.baseline_cells(res) == ["always_go", "gap", "planner_x"]


def test_learning_figure_has_a_panel_per_family_and_one_for_the_rest(tmp_path, monkeypatch):
    curve = {"env_steps": [1, 2, 3], "per_seed": [[0.1, 0.5, 0.8], [0.2, 0.6, 0.9]]}
    cells = {n: {**_cell(n, [0.8, 0.9]), "curve": curve} for n in ("base", "full", "brand_new")}
    drawn = {}
    monkeypatch.setattr(F, "learning_panels", lambda panels, path, **kw: drawn.update(panels=panels, **kw))
    F.learning_figure(RS.Results(cells), str(tmp_path / "curves.png"))
    panels = {k: sorted(v) for k, v in drawn["panels"].items() if v}
    assert panels == {"Base and the ISI configurations": ["base"], "ISI(a) with TP and IS": ["full"],
                      "told the true states": ["base"], "the GNN variants": ["full"], "other cells": ["brand_new"]}
    path = jaxnav.plots.learning_panels(drawn["panels"], str(tmp_path / "curves.png"), references={"planner": 0.9})
    assert os.path.getsize(path) > 1000


def test_interrupted_baselines_resume_after_the_last_finished_policy(smoke, tmp_path, monkeypatch):
    """run_baselines keeps each finished (policy, test condition) in results/<tier>/partial/ and a
    second run takes those over instead of evaluating them again; the partial file goes at the end."""
    results, _ = smoke
    p = plan(SPEC, "smoke")
    out = str(tmp_path / "results")
    rows = [dict(r, completion_rate_mean=0.123) for r in C.read_summary(results, "baselines")["eval"]["always_go"]["p_sweep"]]
    partial = C.partial_path(out, "baselines")
    os.makedirs(os.path.dirname(partial))
    with open(partial, "w") as f:
        json.dump({"episodes": p.episodes, "eval": {"always_go": {"p_sweep": rows}}}, f)

    def no_evaluation(*a, **kw):
        raise AssertionError("a finished baseline was evaluated again")

    monkeypatch.setattr(C, "evaluate_policy", no_evaluation)
    s = C.run_baselines(p, out)
    assert s["eval"]["always_go"]["p_sweep"] == rows and not os.path.exists(partial)
    assert C.read_summary(out, "baselines")["eval"] == s["eval"]
    # a finished summary keeps its rows: a policy added to the spec is the only thing evaluated
    assert C.missing_baselines(p, out) == []
    more = dataclasses.replace(p, baselines=p.baselines + ("always_wait",))
    assert C.missing_baselines(more, out) == ["always_wait/p_sweep"]
    asked = []

    def only_the_new_one(name, **kw):
        asked.append(name)
        from jaxnav.evaluate.table import EvalTable

        return EvalTable(rows=[dict(r, method=name) for r in rows])

    monkeypatch.setattr(C, "evaluate_policy", only_the_new_one)
    s = C.run_baselines(more, out)
    assert asked == ["always_wait"] and s["eval"]["always_go"]["p_sweep"] == rows
    assert s["kept_from"]["rows"] == ["always_go/p_sweep"] and C.missing_baselines(more, out) == []



def test_a_tier_takes_over_the_baselines_another_tier_finished(smoke, tmp_path, monkeypatch):
    """baselines_from: the rows the named tier finished on as many scenarios are taken over (and
    named in reused_from), nothing is evaluated again; other scenario counts are not taken."""
    import dataclasses

    results, _ = smoke
    p = dataclasses.replace(plan(SPEC, "smoke"), baselines_from="default")
    other = C.read_summary(results, "baselines")
    os.makedirs(tmp_path / "default" / "cells")
    (tmp_path / "default" / "cells" / "baselines.json").write_text(json.dumps({**other, "git_commit": "abc"}))

    def no_evaluation(*a, **kw):
        raise AssertionError("a baseline the other tier finished was evaluated again")

    monkeypatch.setattr(C, "evaluate_policy", no_evaluation)
    s = C.run_baselines(p, str(tmp_path / "smoke"))
    assert s["eval"] == other["eval"]
    assert s["reused_from"] == {"tier": "default", "git_commit": "abc", "rows": ["always_go/p_sweep"]}
    (tmp_path / "default" / "cells" / "baselines.json").write_text(json.dumps({**other, "episodes": 1000}))
    assert C.reusable_baselines(p, str(tmp_path / "smoke")) == ({}, None)
    assert C.reusable_baselines(plan(SPEC, "smoke"), str(tmp_path / "smoke")) == ({}, None)
    assert plan(SPEC, "paper").baselines_from == "default"

def test_the_commit_a_summary_records_ignores_the_studys_own_results(tmp_path):
    import subprocess

    git = lambda *a: subprocess.run(["git", *a], cwd=tmp_path, check=True, capture_output=True)
    git("init", "-q")
    git("-c", "user.email=t@t", "-c", "user.name=t", "commit", "-q", "--allow-empty", "-m", "x")
    for name in ("results/default/cells/a.json", "code.py"):
        os.makedirs(os.path.dirname(tmp_path / name), exist_ok=True)
        (tmp_path / name).write_text("1\n")
    git("add", ".")
    git("-c", "user.email=t@t", "-c", "user.name=t", "commit", "-q", "-m", "y")
    head = git("rev-parse", "HEAD").stdout.decode().strip()
    assert C.git_commit(str(tmp_path)) == head
    (tmp_path / "results/default/cells/a.json").write_text("2\n")     # a summary the study rewrote
    assert C.git_commit(str(tmp_path)) == head
    (tmp_path / "code.py").write_text("2\n")                          # the code changed
    assert C.git_commit(str(tmp_path)) == head + "+dirty"
    assert C.git_commit(str(tmp_path / "nowhere")) == "unknown"


def test_a_retrained_cell_is_compared_figure_by_figure_against_twice_the_pooled_seed_std(tmp_path, capsys):
    def write(d, cells):
        os.makedirs(d / "cells", exist_ok=True)
        for c in cells:
            (d / "cells" / f"{c['cell']}.json").write_text(json.dumps(c))
    # margin by hand: s = 0.01 and 0.02 -> pooled sqrt((1e-4 + 4e-4) / 2) = 0.01581, twice 0.03162
    r = compare_values([0.90, 0.91, 0.92], [0.92, 0.94, 0.96])
    assert math.isclose(r["margin"], 2 * math.sqrt(2.5e-4)) and math.isclose(r["diff"], 0.03)
    assert r["within"] and not r["identical"]
    assert not compare_values([0.90, 0.91, 0.92], [0.94, 0.95, 0.96])["within"]          # diff 0.04
    assert compare_values([0.9], [0.9])["within"] and not compare_values([0.9], [0.91])["within"]
    assert config_differences({"ppo": {"lr": 1, "n": 2}, "run": {"run_dir": "a"}},
                              {"ppo": {"lr": 1, "n": 3}, "run": {"run_dir": "b"}}) == ["ppo.n"]
    committed, again, other = tmp_path / "committed", tmp_path / "again", tmp_path / "other"
    write(committed, [_cell("base", [0.90, 0.91, 0.92]), _cell("isi_a", [0.80, 0.81, 0.82])])
    write(again, [_cell("base", [0.92, 0.94, 0.96])])
    write(other, [{**_cell("base", [0.95, 0.96, 0.97]), "config": {"world": {"layout": "t_junction"}}}])
    res = compare_dirs(str(committed), str(again))
    assert list(res["cells"]) == ["base"] and res["within"] and len(res["cells"]["base"]["rows"]) == 3
    out = compare_dirs(str(committed), str(other))
    assert not out["within"] and out["cells"]["base"]["config_diff"] == ["world.layout"]
    assert not any(r["within"] for r in out["cells"]["base"]["rows"])
    args = ["--spec", SPEC, "--tier", "smoke", "--results", str(committed), "--compare"]
    assert study_cli.main(args + [str(again)]) == 0
    assert "3 of 3 within the noise" in capsys.readouterr().out
    assert study_cli.main(args + [str(other)]) == 1
    assert "configs differ in: world.layout" in capsys.readouterr().out
    assert study_cli.main(args + [str(again), "--only", "isi_a"]) == 2          # not retrained: named
    assert "isi_a" in capsys.readouterr().err


def test_only_baselines_trains_no_cell(smoke, tmp_path):
    import shutil

    results, runs = smoke
    out = str(tmp_path / "results")
    shutil.copytree(results, out)
    os.remove(os.path.join(out, "cells", "base.json"))             # an unfinished cell
    assert study_cli.main(["--spec", SPEC, "--tier", "smoke", "--only", "baselines", "--results", out,
                           "--runs", str(tmp_path / "runs"), "--quiet"]) == 0
    assert sorted(os.listdir(os.path.join(out, "cells"))) == ["baselines.json", "isi_gt.json"]
    assert not os.path.exists(tmp_path / "runs")


def test_paired_adds_where_the_learner_loses_to_a_finished_cell(smoke, tmp_path, monkeypatch, capsys):
    import shutil

    results, runs = smoke
    out = str(tmp_path / "results")
    shutil.copytree(results, out)
    monkeypatch.setattr(C, "PAIRED_AGAINST", "always_go")      # a cheap reference policy for the test
    monkeypatch.setattr(C, "PAIRED_P", (0.5,))
    assert study_cli.main(["--spec", SPEC, "--tier", "smoke", "--results", out, "--runs", runs, "--only", "base",
                           "--paired"]) == 0
    s = C.read_summary(out, "base")
    t = s["paired"]["0.5"]
    assert s["paired"]["against"] == "always_go" and t["episodes"] == 8          # 8 scenarios x 1 seed
    assert sum(t["pairs"].values()) == pytest.approx(1.0)
    row = s["eval"]["p_sweep"][0]
    assert t["learner"]["goal"] == pytest.approx(row["completion_rate_mean"])    # the same episodes
    text = open(os.path.join(out, "RESULTS.md")).read()
    section = text[text.index("## Where the learners lose"):]
    assert "| Base (`base`) | 0.5 |" in section
    assert study_cli.main(["--spec", SPEC, "--tier", "smoke", "--results", str(tmp_path / "empty"), "--runs", runs,
                           "--only", "base", "--paired"]) == 2              # no finished summary there
    assert "no finished summary" in capsys.readouterr().err


def test_the_paper_protocol_verdicts_show_once_their_cells_are_measured():
    entries = load_spec(SPEC)["claims"]
    protocol = [e for e in entries if e.get("section") == "paper_protocol"]
    assert {e["name"] for e in protocol} >= {"ISI(a) +76.9 % over Base, the paper's protocol"}
    without = "\n".join(R._verdicts(RS.Results({"base": _cell("base", [0.5] * 3)}), entries))
    assert "### Under the paper's own protocol" not in without
    res = RS.Results({"paper_base": _cell("paper_base", [0.0, 0.0, 0.0]),
                      "paper_isi_a": _cell("paper_isi_a", [0.72, 0.74, 0.69])})
    text = "\n".join(R._verdicts(res, entries))
    assert "### Under the paper's own protocol" in text
    row = next(line for line in text.splitlines() if line.startswith("| ISI(a) +76.9 % over Base, the paper's protocol"))
    assert "relative: unbounded (paper_base completion 0)" in row and "**holds**" in row
